// State dicts in PyTorch's torch.save format (nav/state_dict.h): a zip (libtorch's
// caffe2::serialize reader/writer, which torch.save itself uses) holding data.pkl, a pickle of
// an OrderedDict name -> torch._utils._rebuild_tensor_v2(storage, offset, size, stride, ...),
// and one record data/<key> per storage with its raw little-endian bytes.
#include "nav/state_dict.h"

#include <caffe2/serialize/inline_container.h>

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <memory>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <system_error>
#include <unordered_map>
#include <unordered_set>

#include "common/files.h"

namespace erz::nav {
namespace {

using torch::Tensor;

std::string ShapeString(c10::IntArrayRef sizes) {
  std::ostringstream out;
  out << sizes;
  return out.str();
}

// ---- the storage types torch.save names, by dtype ----

struct StorageType {
  c10::ScalarType dtype;
  const char* name;  // in module torch
};
constexpr StorageType kStorageTypes[] = {
    {c10::kFloat, "FloatStorage"}, {c10::kDouble, "DoubleStorage"},
    {c10::kHalf, "HalfStorage"},   {c10::kBFloat16, "BFloat16Storage"},
    {c10::kLong, "LongStorage"},   {c10::kInt, "IntStorage"},
    {c10::kShort, "ShortStorage"}, {c10::kChar, "CharStorage"},
    {c10::kByte, "ByteStorage"},   {c10::kBool, "BoolStorage"}};

const char* StorageName(c10::ScalarType dtype) {
  for (const auto& t : kStorageTypes) {
    if (t.dtype == dtype) return t.name;
  }
  return nullptr;
}

// ---- pickle writer (protocol 2, the opcodes torch.save emits for a state dict) ----

class PickleWriter {
 public:
  void Proto() { out_ += "\x80\x02"; }
  void Global(const std::string& module, const std::string& name) {
    out_ += 'c';
    out_ += module + '\n' + name + '\n';
  }
  void Mark() { out_ += '('; }
  void Tuple() { out_ += 't'; }
  void EmptyTuple() { out_ += ')'; }
  void Reduce() { out_ += 'R'; }
  void BinPersId() { out_ += 'Q'; }
  void SetItems() { out_ += 'u'; }
  void NewFalse() { out_ += '\x89'; }
  void Stop() { out_ += '.'; }
  void String(const std::string& s) {
    out_ += 'X';
    Le(static_cast<std::uint64_t>(s.size()), 4);
    out_ += s;
  }
  void Int(std::int64_t v) {
    if (v >= 0 && v < 256) {
      out_ += 'K';
      Le(static_cast<std::uint64_t>(v), 1);
    } else if (v >= 0 && v < 65536) {
      out_ += 'M';
      Le(static_cast<std::uint64_t>(v), 2);
    } else if (v >= INT32_MIN && v <= INT32_MAX) {
      out_ += 'J';
      Le(static_cast<std::uint64_t>(static_cast<std::uint32_t>(static_cast<std::int32_t>(v))), 4);
    } else {
      out_ += '\x8a';
      out_ += '\x08';
      Le(static_cast<std::uint64_t>(v), 8);
    }
  }
  void EmptyOrderedDict() {  // collections.OrderedDict()
    Global("collections", "OrderedDict");
    EmptyTuple();
    Reduce();
  }
  const std::string& bytes() const { return out_; }

 private:
  void Le(std::uint64_t v, int n) {
    for (int i = 0; i < n; ++i) out_ += static_cast<char>((v >> (8 * i)) & 0xff);
  }
  std::string out_;
};

// ---- pickle reader: the subset torch.save / torch::pickle_save state dicts use ----

struct Value;
using ValuePtr = std::shared_ptr<Value>;
struct Value {
  // kStorage holds a 1-D tensor of a whole storage; kTensor a tensor rebuilt over one.
  enum class Kind {
    kNone,
    kBool,
    kInt,
    kFloat,
    kString,
    kTuple,
    kList,
    kDict,
    kGlobal,
    kStorage,
    kTensor
  };
  Kind kind = Kind::kNone;
  std::int64_t i = 0;
  double f = 0;
  std::string s;  // string, or "module.name" of a global
  std::vector<ValuePtr> items;
  std::vector<std::pair<ValuePtr, ValuePtr>> dict;
  Tensor tensor;  // storage (1-D) or tensor
};

ValuePtr Make(Value::Kind kind) {
  auto v = std::make_shared<Value>();
  v->kind = kind;
  return v;
}

class Unpickler {
 public:
  using StorageLoader =
      std::function<Tensor(const std::string& key, c10::ScalarType dtype, std::int64_t numel)>;
  Unpickler(const std::string& data, StorageLoader load) : data_(data), load_(std::move(load)) {}
  // A pickle can make a list or dict hold itself (APPEND / SETITEM of its own memo entry), a
  // cycle of shared_ptrs that would outlive everything: the mutable containers are emptied here,
  // so the values Run returned are usable only while the Unpickler lives.
  ~Unpickler() {
    for (const ValuePtr& c : containers_) {
      c->items.clear();
      c->dict.clear();
    }
  }
  Unpickler(const Unpickler&) = delete;
  Unpickler& operator=(const Unpickler&) = delete;

  ValuePtr Run() {
    // The opcode table reads best one case a line.
    // clang-format off
    while (true) {
      const auto op = static_cast<unsigned char>(Bytes(1)[0]);
      switch (op) {
        case 0x80: Bytes(1); break;  // PROTO
        case 0x95: Bytes(8); break;  // FRAME
        case 'c': {
          std::string module = Line();
          std::string name = Line();
          Push(Global(module + "." + name));
          break;
        }
        case 0x93: {  // STACK_GLOBAL
          std::string name = PopString(), module = PopString();
          Push(Global(module + "." + name));
          break;
        }
        case 'q': memo_[Uint(1)] = Top(); break;
        case 'r': memo_[Uint(4)] = Top(); break;
        case 0x94: memo_[memo_.size()] = Top(); break;  // MEMOIZE
        case 'h': Push(Memo(Uint(1))); break;
        case 'j': Push(Memo(Uint(4))); break;
        case '(': marks_.push_back(stack_.size()); break;
        case ')': Push(Make(Value::Kind::kTuple)); break;
        case 't': Push(Tuple(PopToMark())); break;
        case 0x85: case 0x86: case 0x87: {  // TUPLE1..3
          const std::size_t n = op - 0x84;
          // The n items must lie above the latest MARK, as Pop's do.
          if (stack_.size() < n + (marks_.empty() ? 0 : marks_.back())) Fail("stack underflow");
          std::vector<ValuePtr> items(stack_.end() - n, stack_.end());
          stack_.resize(stack_.size() - n);
          Push(Tuple(std::move(items)));
          break;
        }
        case ']': Push(Container(Value::Kind::kList)); break;
        case 'a': { ValuePtr v = Pop(); List(Top()).items.push_back(v); break; }
        case 'e': {
          auto items = PopToMark();
          auto& list = List(Top()).items;
          list.insert(list.end(), items.begin(), items.end());
          break;
        }
        case '}': Push(Container(Value::Kind::kDict)); break;
        case 's': {
          ValuePtr v = Pop(), k = Pop();
          Dict(Top()).dict.emplace_back(k, v);
          break;
        }
        case 'u': {
          auto items = PopToMark();
          if (items.size() % 2 != 0) Fail("SETITEMS with an odd number of items");
          auto& dict = Dict(Top()).dict;
          for (std::size_t k = 0; k + 1 < items.size(); k += 2) {
            dict.emplace_back(items[k], items[k + 1]);
          }
          break;
        }
        case 'R': {
          ValuePtr args = Pop(), callable = Pop();
          Push(Call(*callable, *args));
          break;
        }
        case 'Q': Push(PersistentLoad(*Pop())); break;
        case 'b': Pop(); Top(); break;  // BUILD: state (an OrderedDict's _metadata) is dropped
        case 'N': Push(Make(Value::Kind::kNone)); break;
        case 0x88: case 0x89: {
          ValuePtr v = Make(Value::Kind::kBool);
          v->i = op == 0x88;
          Push(v);
          break;
        }
        case 'K': PushInt(static_cast<std::int64_t>(Uint(1))); break;
        case 'M': PushInt(static_cast<std::int64_t>(Uint(2))); break;
        case 'J': PushInt(static_cast<std::int32_t>(static_cast<std::uint32_t>(Uint(4)))); break;
        case 0x8a: {  // LONG1
          const std::size_t n = Uint(1);
          if (n > 8) Fail("integer wider than 64 bits");
          std::uint64_t u = n ? Uint(n) : 0;
          if (n > 0 && n < 8 && (u >> (8 * n - 1)) & 1) u |= ~std::uint64_t{0} << (8 * n);
          PushInt(static_cast<std::int64_t>(u));
          break;
        }
        case 'G': {  // BINFLOAT, big-endian
          const char* b = Bytes(8);
          std::uint64_t u = 0;
          for (int k = 0; k < 8; ++k) u = (u << 8) | static_cast<unsigned char>(b[k]);
          ValuePtr v = Make(Value::Kind::kFloat);
          std::memcpy(&v->f, &u, sizeof u);
          Push(v);
          break;
        }
        case 'X': case 'T': case 'B': PushString(Uint(4)); break;  // BINUNICODE/BINSTRING/BINBYTES
        case 0x8c: case 'U': case 'C': PushString(Uint(1)); break;  // SHORT_*
        case 0x8d: case 0x8e: PushString(Uint(8)); break;           // BINUNICODE8/BINBYTES8
        case '.': {
          ValuePtr result = Pop();
          return result;
        }
        default: {
          char hex[8];
          std::snprintf(hex, sizeof hex, "0x%02x", op);
          Fail(std::string("unsupported pickle opcode ") + hex);
        }
      }
    }
    // clang-format on
  }

 private:
  [[noreturn]] void Fail(const std::string& why) const {
    throw std::invalid_argument(why + " (at byte " + std::to_string(pos_) + " of data.pkl)");
  }
  const char* Bytes(std::size_t n) {
    if (n > data_.size() - pos_) Fail("truncated pickle");
    const char* p = data_.data() + pos_;
    pos_ += n;
    return p;
  }
  std::uint64_t Uint(std::size_t n) {
    const char* b = Bytes(n);
    std::uint64_t u = 0;
    for (std::size_t k = 0; k < n; ++k)
      u |= std::uint64_t{static_cast<unsigned char>(b[k])} << (8 * k);
    return u;
  }
  std::string Line() {
    const std::size_t end = data_.find('\n', pos_);
    if (end == std::string::npos) Fail("truncated pickle");
    std::string s = data_.substr(pos_, end - pos_);
    pos_ = end + 1;
    return s;
  }
  void Push(ValuePtr v) { stack_.push_back(std::move(v)); }
  void PushInt(std::int64_t i) {
    ValuePtr v = Make(Value::Kind::kInt);
    v->i = i;
    Push(v);
  }
  void PushString(std::uint64_t n) {
    if (n > data_.size() - pos_) Fail("truncated pickle");
    ValuePtr v = Make(Value::Kind::kString);
    v->s.assign(Bytes(n), n);
    Push(v);
  }
  ValuePtr Pop() {
    if (stack_.empty() || (!marks_.empty() && stack_.size() <= marks_.back())) {
      Fail("stack underflow");
    }
    ValuePtr v = std::move(stack_.back());
    stack_.pop_back();
    return v;
  }
  const ValuePtr& Top() const {
    if (stack_.empty()) Fail("stack underflow");
    return stack_.back();
  }
  std::string PopString() {
    ValuePtr v = Pop();
    if (v->kind != Value::Kind::kString) Fail("STACK_GLOBAL needs strings");
    return v->s;
  }
  ValuePtr Memo(std::uint64_t key) const {
    auto it = memo_.find(key);
    if (it == memo_.end()) Fail("unknown memo key " + std::to_string(key));
    return it->second;
  }
  std::vector<ValuePtr> PopToMark() {
    if (marks_.empty()) Fail("no MARK");
    const std::size_t mark = marks_.back();
    marks_.pop_back();
    if (mark > stack_.size()) Fail("stack underflow below MARK");
    std::vector<ValuePtr> items(stack_.begin() + static_cast<std::ptrdiff_t>(mark), stack_.end());
    stack_.resize(mark);
    return items;
  }
  Value& List(const ValuePtr& v) const {
    if (v->kind != Value::Kind::kList) Fail("APPEND to a non-list");
    return *v;
  }
  Value& Dict(const ValuePtr& v) const {
    if (v->kind != Value::Kind::kDict) Fail("SETITEM on a non-dict");
    return *v;
  }
  static ValuePtr Tuple(std::vector<ValuePtr> items) {
    ValuePtr v = Make(Value::Kind::kTuple);
    v->items = std::move(items);
    return v;
  }
  static ValuePtr Global(std::string name) {
    ValuePtr v = Make(Value::Kind::kGlobal);
    v->s = std::move(name);
    return v;
  }
  std::vector<std::int64_t> Ints(const Value& v, const char* what) const {
    if (v.kind != Value::Kind::kTuple && v.kind != Value::Kind::kList) {
      Fail(std::string(what) + " is not a tuple");
    }
    std::vector<std::int64_t> out;
    for (const auto& item : v.items) {
      if (item->kind != Value::Kind::kInt) Fail(std::string(what) + " holds a non-integer");
      out.push_back(item->i);
    }
    return out;
  }

  // A list or dict: mutable after it is made, so kept to be emptied at the end (~Unpickler).
  ValuePtr Container(Value::Kind kind) {
    ValuePtr v = Make(kind);
    containers_.push_back(v);
    return v;
  }

  ValuePtr Call(const Value& callable, const Value& args) {
    if (callable.kind != Value::Kind::kGlobal) Fail("REDUCE on a non-global");
    if (args.kind != Value::Kind::kTuple) Fail("REDUCE without an argument tuple");
    const std::string& name = callable.s;
    const auto& a = args.items;
    if (name == "collections.OrderedDict") {
      if (!a.empty()) Fail("OrderedDict with arguments");
      return Container(Value::Kind::kDict);
    }
    if (name == "torch._utils._rebuild_tensor_v2" || name == "torch._utils._rebuild_tensor") {
      if (a.size() < 4 || a[0]->kind != Value::Kind::kStorage || a[1]->kind != Value::Kind::kInt) {
        Fail("bad arguments to " + name);
      }
      const Tensor& storage = a[0]->tensor;
      const std::int64_t offset = a[1]->i;
      const auto sizes = Ints(*a[2], "tensor size");
      const auto strides = Ints(*a[3], "tensor stride");
      if (sizes.size() != strides.size() || offset < 0) Fail("bad tensor geometry");
      std::int64_t last = offset, numel = 1;
      for (std::size_t k = 0; k < sizes.size(); ++k) {
        if (sizes[k] < 0 || strides[k] < 0) Fail("negative tensor size or stride");
        numel *= sizes[k];
        last += (sizes[k] - 1) * strides[k];
      }
      if (numel > 0 && last >= storage.numel()) Fail("tensor reaches past its storage");
      ValuePtr v = Make(Value::Kind::kTensor);
      v->tensor = numel > 0 ? storage.as_strided(sizes, strides, offset)
                            : torch::empty(sizes, storage.options());
      return v;
    }
    if (name == "torch._utils._rebuild_parameter" ||
        name == "torch._utils._rebuild_parameter_with_state" ||
        name == "torch.jit._pickle.restore_type_tag") {
      if (a.empty()) Fail("bad arguments to " + name);
      return a[0];
    }
    Fail("unsupported pickle global '" + name + "'");
  }

  ValuePtr PersistentLoad(const Value& pid) {
    if (pid.kind != Value::Kind::kTuple || pid.items.size() < 5 ||
        pid.items[0]->kind != Value::Kind::kString || pid.items[0]->s != "storage" ||
        pid.items[1]->kind != Value::Kind::kGlobal || pid.items[2]->kind != Value::Kind::kString ||
        pid.items[4]->kind != Value::Kind::kInt || pid.items[4]->i < 0) {
      Fail("unsupported persistent id (expected a storage)");
    }
    const std::string& type = pid.items[1]->s;
    const std::string& key = pid.items[2]->s;
    auto cached = storages_.find(key);
    if (cached == storages_.end()) {
      std::optional<c10::ScalarType> dtype;
      for (const auto& t : kStorageTypes) {
        if (type == std::string("torch.") + t.name) dtype = t.dtype;
      }
      if (!dtype) Fail("unsupported storage type '" + type + "'");
      cached = storages_.emplace(key, load_(key, *dtype, pid.items[4]->i)).first;
    }
    ValuePtr v = Make(Value::Kind::kStorage);
    v->tensor = cached->second;
    return v;
  }

  const std::string& data_;
  StorageLoader load_;
  std::size_t pos_ = 0;
  std::vector<ValuePtr> stack_;
  std::vector<ValuePtr> containers_;  // every list and dict made (see ~Unpickler)
  std::vector<std::size_t> marks_;
  std::unordered_map<std::uint64_t, ValuePtr> memo_;
  std::unordered_map<std::string, Tensor> storages_;
};

bool HasPrefix(const std::string& name, const std::vector<std::string>& prefixes) {
  for (const auto& p : prefixes) {
    if (name.compare(0, p.size(), p) == 0) return true;
  }
  return false;
}

std::string NameList(const std::vector<std::string>& names) {
  constexpr std::size_t kShown = 10;
  std::string out;
  for (std::size_t k = 0; k < names.size() && k < kShown; ++k) {
    out += (k ? ", " : "") + names[k];
  }
  if (names.size() > kShown) out += ", ... (" + std::to_string(names.size() - kShown) + " more)";
  return out;
}

void Collect(const torch::nn::Module& module, const std::string& prefix,
             std::vector<std::pair<std::string, Tensor>>& out) {
  for (const auto& p : module.named_parameters(/*recurse=*/false)) {
    if (p.value().defined()) out.emplace_back(prefix + p.key(), p.value());
  }
  for (const auto& b : module.named_buffers(/*recurse=*/false)) {
    if (b.value().defined()) out.emplace_back(prefix + b.key(), b.value());
  }
  for (const auto& child : module.named_children()) {
    Collect(*child.value(), prefix + child.key() + ".", out);
  }
}

}  // namespace

std::vector<std::pair<std::string, Tensor>> StateDict(const torch::nn::Module& module) {
  std::vector<std::pair<std::string, Tensor>> out;
  Collect(module, "", out);
  return out;
}

void SaveStateDict(const torch::nn::Module& module, const std::filesystem::path& path) {
  const auto entries = StateDict(module);
  std::vector<Tensor> data;
  PickleWriter pickle;
  pickle.Proto();
  pickle.EmptyOrderedDict();
  pickle.Mark();
  for (std::size_t k = 0; k < entries.size(); ++k) {
    const auto& [name, tensor] = entries[k];
    const char* storage = StorageName(tensor.scalar_type());
    if (!storage) {
      throw std::runtime_error("SaveStateDict(" + path.string() + "): entry '" + name +
                               "' has an unsupported dtype");
    }
    Tensor t = tensor.detach().to(torch::kCPU).contiguous();
    if (t.storage_offset() != 0 ||
        t.storage().nbytes() != static_cast<std::size_t>(t.numel()) * t.element_size()) {
      t = t.clone();  // a view: save only its own elements
    }
    data.push_back(t);
    pickle.String(name);
    pickle.Global("torch._utils", "_rebuild_tensor_v2");
    pickle.Mark();
    pickle.Mark();  // persistent id ('storage', type, key, location, numel)
    pickle.String("storage");
    pickle.Global("torch", storage);
    pickle.String(std::to_string(k));
    pickle.String("cpu");
    pickle.Int(t.numel());
    pickle.Tuple();
    pickle.BinPersId();
    pickle.Int(0);
    pickle.Mark();
    for (auto s : t.sizes()) pickle.Int(s);
    pickle.Tuple();
    pickle.Mark();
    for (auto s : t.strides()) pickle.Int(s);
    pickle.Tuple();
    pickle.NewFalse();          // requires_grad
    pickle.EmptyOrderedDict();  // backward hooks
    pickle.Tuple();
    pickle.Reduce();
  }
  pickle.SetItems();
  pickle.Stop();

  auto fail = [&](const std::string& why) {
    throw std::runtime_error("SaveStateDict: cannot write " + path.string() + ": " + why);
  };
  std::string error;
  try {
    AtomicFileWriter out(path);
    // The writer's destructor finalizes the archive and would throw from there if the sink
    // failed, so the sink never throws: it records the failure for us to rethrow afterwards.
    std::string sink_error;
    {
      caffe2::serialize::PyTorchStreamWriter writer([&](const void* buf, std::size_t n) {
        if (sink_error.empty()) {
          try {
            out.Write(buf, n);
          } catch (const std::exception& e) {
            sink_error = e.what();
          }
        }
        return n;
      });
      writer.writeRecord("data.pkl", pickle.bytes().data(), pickle.bytes().size());
      for (std::size_t k = 0; k < data.size(); ++k) {
        writer.writeRecord("data/" + std::to_string(k), data[k].data_ptr(), data[k].nbytes());
      }
      writer.writeEndOfFile();
    }
    if (sink_error.empty()) {
      out.Commit();
    } else {
      error = sink_error;  // `out` removes its temporary file
    }
  } catch (const std::exception& e) {
    error = e.what();
  }
  if (!error.empty()) fail(error);
}

std::vector<std::pair<std::string, Tensor>> ReadStateDict(const std::filesystem::path& path) {
  const std::string where = "state dict " + path.string();
  char magic[4] = {};
  {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw std::runtime_error("cannot open " + where);
    in.read(magic, sizeof magic);
  }
  if (magic[0] == '\x80') {
    throw std::invalid_argument(where +
                                " is in torch.save's legacy (pre-1.6) format; re-save it "
                                "with torch.save(sd, path) from torch >= 1.6");
  }
  if (std::memcmp(magic, "PK\x03\x04", 4) != 0) {
    throw std::invalid_argument(where + " is not a torch.save zip file");
  }
  std::vector<std::pair<std::string, Tensor>> out;
  try {
    caffe2::serialize::PyTorchStreamReader reader(path.string());
    auto [pkl_ptr, pkl_size] = reader.getRecord("data.pkl");
    const std::string pkl(static_cast<const char*>(pkl_ptr.get()), pkl_size);
    Unpickler unpickler(
        pkl, [&](const std::string& key, c10::ScalarType dtype, std::int64_t numel) {
          const std::string record = "data/" + key;
          if (!reader.hasRecord(record)) throw std::invalid_argument("missing record " + record);
          auto [ptr, size] = reader.getRecord(record);
          // Checked before allocating, so that a corrupt numel cannot ask for any amount of memory.
          const std::size_t item = c10::elementSize(dtype);
          if (size % item != 0 || size / item != static_cast<std::uint64_t>(numel)) {
            throw std::invalid_argument("record " + record + " holds " + std::to_string(size) +
                                        " bytes, its storage needs " + std::to_string(numel) +
                                        " x " + std::to_string(item));
          }
          Tensor t = torch::empty({numel}, torch::dtype(dtype));
          if (size > 0) std::memcpy(t.data_ptr(), ptr.get(), size);
          return t;
        });
    const ValuePtr root = unpickler.Run();
    if (root->kind != Value::Kind::kDict) throw std::invalid_argument("not a dict");
    std::unordered_map<std::string, std::size_t> index;
    for (const auto& [key, value] : root->dict) {
      if (key->kind != Value::Kind::kString) throw std::invalid_argument("a key is not a string");
      if (value->kind != Value::Kind::kTensor) {
        throw std::invalid_argument("entry '" + key->s + "' is not a tensor");
      }
      auto [it, inserted] = index.emplace(key->s, out.size());
      if (inserted) {
        out.emplace_back(key->s, value->tensor);
      } else {
        out[it->second].second = value->tensor;  // Python's dict keeps the last value
      }
    }
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(where + ": " + e.what());
  } catch (const c10::Error& e) {
    throw std::invalid_argument(where + ": " + e.what_without_backtrace());
  }
  return out;
}

LoadReport LoadStateDict(torch::nn::Module& module, const std::filesystem::path& path,
                         const LoadOptions& options) {
  const auto file = ReadStateDict(path);
  const auto target = StateDict(module);
  std::unordered_map<std::string, std::size_t> index;
  for (std::size_t k = 0; k < target.size(); ++k) index.emplace(target[k].first, k);

  const std::string where = "LoadStateDict(" + path.string() + "): ";
  LoadReport report;
  std::vector<std::pair<Tensor, Tensor>> copies;  // (module tensor, file tensor)
  std::unordered_set<std::string> loaded;
  for (const auto& [name, tensor] : file) {
    if (HasPrefix(name, options.ignore_prefixes)) {
      report.ignored.push_back(name);
      continue;
    }
    auto it = index.find(name);
    if (it == index.end()) {
      report.unexpected.push_back(name);
      continue;
    }
    const Tensor& dst = target[it->second].second;
    if (dst.sizes() != tensor.sizes()) {
      throw std::invalid_argument(where + "entry '" + name + "' has shape " +
                                  ShapeString(tensor.sizes()) + " in the file, " +
                                  ShapeString(dst.sizes()) + " in the module");
    }
    if (dst.scalar_type() != tensor.scalar_type()) {
      throw std::invalid_argument(where + "entry '" + name + "' has dtype " +
                                  std::string(c10::toString(tensor.scalar_type())) +
                                  " in the file, " + c10::toString(dst.scalar_type()) +
                                  " in the module");
    }
    copies.emplace_back(dst, tensor);
    report.loaded.push_back(name);
    loaded.insert(name);
  }
  for (const auto& [name, tensor] : target) {
    if (!loaded.count(name) && !HasPrefix(name, options.ignore_prefixes)) {
      report.missing.push_back(name);
    }
  }
  if (options.strict && (!report.missing.empty() || !report.unexpected.empty())) {
    std::string why;
    if (!report.missing.empty()) {
      why += std::to_string(report.missing.size()) + " missing entries (" +
             NameList(report.missing) + ")";
    }
    if (!report.unexpected.empty()) {
      why += std::string(why.empty() ? "" : "; ") + std::to_string(report.unexpected.size()) +
             " unexpected entries (" + NameList(report.unexpected) + ")";
    }
    throw std::invalid_argument(where + why);
  }
  torch::NoGradGuard no_grad;
  for (auto& [dst, src] : copies) dst.copy_(src);
  return report;
}

}  // namespace erz::nav
