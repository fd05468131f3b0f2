// Columnar tables of doubles and their CBOR encoding (see pipeline/table.h).
#include "pipeline/table.h"

#include <algorithm>
#include <nlohmann/json.hpp>
#include <set>
#include <stdexcept>

namespace erz::pipeline {
namespace {

using nlohmann::json;

constexpr const char* kFormat = "erz-tables/1";
// {"tables": {NAME: {"data": [[v...]...]}}} is four levels deep below the root; anything deeper
// is not this format, and refusing it early keeps a hostile input from recursing the parser.
constexpr int kMaxDepth = 4;

// The DOM parser with a depth limit (nlohmann's CBOR reader recurses once per nesting level).
class DepthLimitedSax {
 public:
  explicit DepthLimitedSax(json* root) : dom_(*root, /*allow_exceptions=*/true) {}
  bool too_deep() const { return too_deep_; }

  bool null() { return dom_.null(); }
  bool boolean(bool v) { return dom_.boolean(v); }
  bool number_integer(json::number_integer_t v) { return dom_.number_integer(v); }
  bool number_unsigned(json::number_unsigned_t v) { return dom_.number_unsigned(v); }
  bool number_float(json::number_float_t v, const json::string_t& s) {
    return dom_.number_float(v, s);
  }
  bool string(json::string_t& v) { return dom_.string(v); }
  bool binary(json::binary_t& v) { return dom_.binary(v); }
  bool start_object(std::size_t n) { return Enter() && dom_.start_object(n); }
  bool key(json::string_t& v) { return dom_.key(v); }
  bool end_object() {
    --depth_;
    return dom_.end_object();
  }
  bool start_array(std::size_t n) { return Enter() && dom_.start_array(n); }
  bool end_array() {
    --depth_;
    return dom_.end_array();
  }
  bool parse_error(std::size_t pos, const std::string& token,
                   const nlohmann::detail::exception& e) {
    return dom_.parse_error(pos, token, e);
  }

 private:
  bool Enter() {
    if (++depth_ > kMaxDepth + 1) {  // the root object is depth 1
      too_deep_ = true;
      return false;
    }
    return true;
  }
  nlohmann::detail::json_sax_dom_parser<json> dom_;
  int depth_ = 0;
  bool too_deep_ = false;
};

[[noreturn]] void Fail(const std::string& what) {
  throw std::invalid_argument("DecodeTables: " + what);
}

}  // namespace

std::vector<double>& Table::Add(const std::string& name) {
  if (name.empty()) throw std::invalid_argument("Table::Add: empty column name");
  const auto it = std::find(names_.begin(), names_.end(), name);
  if (it != names_.end()) return values_[static_cast<std::size_t>(it - names_.begin())];
  names_.push_back(name);
  return values_.emplace_back();
}

const std::vector<double>& Table::Col(const std::string& name) const {
  const auto it = std::find(names_.begin(), names_.end(), name);
  if (it == names_.end()) throw std::invalid_argument("no column '" + name + "'");
  return values_[static_cast<std::size_t>(it - names_.begin())];
}

bool Table::Has(const std::string& name) const {
  return std::find(names_.begin(), names_.end(), name) != names_.end();
}

std::size_t Table::rows() const { return values_.empty() ? 0 : values_.front().size(); }

void Table::Validate() const {
  for (std::size_t i = 0; i < names_.size(); ++i) {
    if (values_[i].size() != rows()) {
      throw std::invalid_argument("column '" + names_[i] + "' has " +
                                  std::to_string(values_[i].size()) + " values, expected " +
                                  std::to_string(rows()) + " (as column '" + names_[0] + "')");
    }
  }
}

std::vector<std::uint8_t> EncodeTables(const Tables& tables) {
  json all = json::object();
  for (const auto& [name, table] : tables) {
    if (name.empty()) throw std::invalid_argument("EncodeTables: empty table name");
    try {
      table.Validate();
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument("EncodeTables: table '" + name + "': " + e.what());
    }
    json data = json::array();
    for (const auto& column : table.columns()) data.push_back(table.Col(column));
    all[name] = {{"columns", table.columns()}, {"rows", table.rows()}, {"data", std::move(data)}};
  }
  return json::to_cbor(json{{"format", kFormat}, {"tables", std::move(all)}});
}

Tables DecodeTables(std::span<const std::uint8_t> bytes) {
  json root;
  DepthLimitedSax sax(&root);
  bool ok = false;
  try {
    ok = json::sax_parse(bytes.begin(), bytes.end(), &sax, nlohmann::detail::input_format_t::cbor,
                         /*strict=*/true);
  } catch (const json::exception& e) {
    Fail(std::string("not valid CBOR (") + e.what() + ")");
  }
  if (sax.too_deep()) Fail("nested deeper than the erz-tables format allows");
  if (!ok) Fail("not valid CBOR");
  if (!root.is_object()) Fail("the top level is not a map");
  const auto format = root.find("format");
  if (format == root.end() || !format->is_string()) Fail("no format tag");
  if (*format != kFormat) {
    Fail("format tag '" + format->get<std::string>() + "', expected '" + kFormat + "'");
  }
  const auto all = root.find("tables");
  if (all == root.end() || !all->is_object()) Fail("no 'tables' map");

  Tables out;
  for (const auto& [name, t] : all->items()) {
    const std::string where = "table '" + name + "': ";
    if (name.empty()) Fail("empty table name");
    if (!t.is_object()) Fail(where + "not a map");
    const auto columns = t.find("columns");
    const auto rows = t.find("rows");
    const auto data = t.find("data");
    if (columns == t.end() || !columns->is_array()) Fail(where + "no 'columns' array");
    if (rows == t.end() || !rows->is_number_unsigned()) Fail(where + "no unsigned 'rows'");
    if (data == t.end() || !data->is_array()) Fail(where + "no 'data' array");
    if (data->size() != columns->size()) {
      Fail(where + std::to_string(columns->size()) + " column names but " +
           std::to_string(data->size()) + " columns of data");
    }
    const auto n_rows = rows->get<std::uint64_t>();
    if (columns->empty() && n_rows != 0) Fail(where + "no columns but 'rows' is not 0");
    Table table;
    std::set<std::string> seen;
    for (std::size_t c = 0; c < columns->size(); ++c) {
      const json& cname = (*columns)[c];
      if (!cname.is_string() || cname.get_ref<const std::string&>().empty()) {
        Fail(where + "column name " + std::to_string(c) + " is not a non-empty string");
      }
      const std::string& col = cname.get_ref<const std::string&>();
      if (!seen.insert(col).second) Fail(where + "duplicate column '" + col + "'");
      const json& values = (*data)[c];
      if (!values.is_array()) Fail(where + "column '" + col + "' is not an array");
      if (values.size() != n_rows) {
        Fail(where + "column '" + col + "' has " + std::to_string(values.size()) +
             " values, expected " + std::to_string(n_rows));
      }
      std::vector<double>& dst = table.Add(col);
      dst.reserve(values.size());
      for (const json& v : values) {
        if (!v.is_number()) {
          Fail(where + "column '" + col + "' holds a " + v.type_name() + ", expected numbers");
        }
        dst.push_back(v.get<double>());
      }
    }
    out.emplace(name, std::move(table));
  }
  return out;
}

}  // namespace erz::pipeline
