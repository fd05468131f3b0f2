#include "nav/state_dict.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <map>
#include <random>
#include <string>

#include "nav/networks.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;

class StateDictTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::random_device rd;
    dir_ = fs::temp_directory_path() / ("erz_state_dict_test_" + std::to_string(rd()));
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

// A tiny module with nested names, a buffer of its own and BatchNorm's int64 counter.
struct TinyImpl : torch::nn::Module {
  explicit TinyImpl(int out = 3, bool with_extra = false) {
    scale = register_parameter("scale", torch::randn({2}));
    offset = register_buffer("offset", torch::randn({2}));
    fc = register_module("fc", torch::nn::Linear(4, out));
    bn = register_module("bn", torch::nn::BatchNorm1d(out));
    if (with_extra) extra = register_module("extra", torch::nn::Linear(2, 2));
  }
  torch::Tensor scale, offset;
  torch::nn::Linear fc{nullptr}, extra{nullptr};
  torch::nn::BatchNorm1d bn{nullptr};
};
TORCH_MODULE(Tiny);

std::map<std::string, torch::Tensor> Snapshot(const torch::nn::Module& m) {
  std::map<std::string, torch::Tensor> out;
  for (const auto& [name, t] : StateDict(m)) out[name] = t.clone();
  return out;
}

void ExpectUnchanged(const torch::nn::Module& m, const std::map<std::string, torch::Tensor>& was) {
  for (const auto& [name, t] : StateDict(m)) EXPECT_TRUE(torch::equal(t, was.at(name))) << name;
}

template <typename Fn>
std::string InvalidArgumentMessage(Fn fn) {
  try {
    fn();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  ADD_FAILURE() << "no std::invalid_argument";
  return "";
}

TEST_F(StateDictTest, TorchOrderOwnParametersThenBuffersThenChildren) {
  Tiny tiny;
  std::vector<std::string> names;
  for (const auto& [name, t] : StateDict(*tiny)) names.push_back(name);
  EXPECT_EQ(names, (std::vector<std::string>{"scale", "offset", "fc.weight", "fc.bias", "bn.weight",
                                             "bn.bias", "bn.running_mean", "bn.running_var",
                                             "bn.num_batches_tracked"}));
  EXPECT_EQ(StateDict(*tiny).back().second.scalar_type(), torch::kLong);
  EXPECT_EQ(StateDict(*tiny).back().second.dim(), 0);
  // The entries alias the module's tensors.
  EXPECT_EQ(StateDict(*tiny)[0].second.data_ptr(), tiny->scale.data_ptr());
}

template <typename Net>
void ExpectRoundTrip(const fs::path& file, Net& a, Net& b) {
  SaveStateDict(*a, file);
  // Seeds differ: b starts different from a (so the equality below is the load's doing).
  bool all_equal = true;
  for (const auto& [name, t] : StateDict(*b)) {
    for (const auto& [name_a, ta] : StateDict(*a)) {
      if (name_a == name && !torch::equal(ta, t)) all_equal = false;
    }
  }
  EXPECT_FALSE(all_equal);
  const LoadReport report = LoadStateDict(*b, file);
  EXPECT_TRUE(report.missing.empty());
  EXPECT_TRUE(report.unexpected.empty());
  EXPECT_TRUE(report.ignored.empty());
  const auto sa = StateDict(*a), sb = StateDict(*b);
  ASSERT_EQ(sa.size(), sb.size());
  ASSERT_EQ(report.loaded.size(), sa.size());
  for (size_t i = 0; i < sa.size(); ++i) {
    EXPECT_EQ(report.loaded[i], sa[i].first);
    EXPECT_EQ(sa[i].first, sb[i].first);
    EXPECT_TRUE(torch::equal(sa[i].second, sb[i].second)) << sa[i].first;
  }
}

TEST_F(StateDictTest, SmallNetworksRoundTripBitExact) {
  torch::manual_seed(11);
  MbraNet a(NetConfig::For(NetSize::kSmall));
  // One training-mode pass moves the BatchNorm statistics and counters off their defaults.
  a->train();
  {
    torch::NoGradGuard no_grad;
    a->forward(NormalizeImages(torch::rand({2, 18, 96, 96})), torch::rand({2, 3, 96, 96}),
               torch::rand({2, 1, 1}), torch::rand({2, 1, 1}), torch::rand({2, 12, 1}));
  }
  bool counted = false;
  for (const auto& [name, t] : StateDict(*a)) {
    // With half-resolution context the obs encoder runs twice a forward (older frames, newest).
    const int64_t passes = a->config().half_res_context ? 2 : 1;
    if (name == "obs_encoder.bn0.num_batches_tracked") counted = t.item<int64_t>() == passes;
  }
  EXPECT_TRUE(counted);
  torch::manual_seed(12);
  MbraNet b(NetConfig::For(NetSize::kSmall));
  ExpectRoundTrip(dir_ / "mbra.pt", a, b);

  torch::manual_seed(13);
  LogoNavNet c(NetConfig::For(NetSize::kSmall));
  torch::manual_seed(14);
  LogoNavNet d(NetConfig::For(NetSize::kSmall));
  ExpectRoundTrip(dir_ / "logonav.pt", c, d);
  EXPECT_FALSE(fs::exists(dir_ / "logonav.pt.tmp"));
}

TEST_F(StateDictTest, ReadStateDictGivesFileOrderAndValues) {
  torch::manual_seed(15);
  Tiny tiny;
  SaveStateDict(*tiny, dir_ / "tiny.pt");
  const auto file = ReadStateDict(dir_ / "tiny.pt");
  const auto ours = StateDict(*tiny);
  ASSERT_EQ(file.size(), ours.size());
  for (size_t i = 0; i < file.size(); ++i) {
    EXPECT_EQ(file[i].first, ours[i].first);
    EXPECT_TRUE(torch::equal(file[i].second, ours[i].second)) << ours[i].first;
    EXPECT_FALSE(file[i].second.requires_grad());
  }
}

TEST_F(StateDictTest, StrictRefusesMissingAndUnexpectedNamingThem) {
  torch::manual_seed(16);
  Tiny with_extra(3, true);
  Tiny plain(3, false);
  SaveStateDict(*with_extra, dir_ / "extra.pt");
  SaveStateDict(*plain, dir_ / "plain.pt");

  const auto before = Snapshot(*plain);
  std::string msg = InvalidArgumentMessage([&] { LoadStateDict(*plain, dir_ / "extra.pt"); });
  EXPECT_NE(msg.find("unexpected"), std::string::npos) << msg;
  EXPECT_NE(msg.find("extra.weight"), std::string::npos) << msg;
  EXPECT_NE(msg.find("extra.bias"), std::string::npos) << msg;
  ExpectUnchanged(*plain, before);

  msg = InvalidArgumentMessage([&] { LoadStateDict(*with_extra, dir_ / "plain.pt"); });
  EXPECT_NE(msg.find("missing"), std::string::npos) << msg;
  EXPECT_NE(msg.find("extra.weight"), std::string::npos) << msg;

  // Non-strict: loads what matches and reports the rest.
  LoadOptions lenient;
  lenient.strict = false;
  const LoadReport r = LoadStateDict(*plain, dir_ / "extra.pt", lenient);
  EXPECT_EQ(r.unexpected, (std::vector<std::string>{"extra.weight", "extra.bias"}));
  EXPECT_TRUE(r.missing.empty());
  EXPECT_EQ(r.loaded.size(), 9u);
  EXPECT_TRUE(torch::equal(plain->fc->weight, with_extra->fc->weight));
  const LoadReport r2 = LoadStateDict(*with_extra, dir_ / "plain.pt", lenient);
  EXPECT_EQ(r2.missing, (std::vector<std::string>{"extra.weight", "extra.bias"}));
}

TEST_F(StateDictTest, ShapeOrDtypeMismatchThrowsNamingTheEntryAndCopiesNothing) {
  torch::manual_seed(17);
  Tiny wide(3), narrow(2);
  SaveStateDict(*wide, dir_ / "wide.pt");
  const auto before = Snapshot(*narrow);
  for (bool strict : {true, false}) {
    LoadOptions options;
    options.strict = strict;
    const std::string msg =
        InvalidArgumentMessage([&] { LoadStateDict(*narrow, dir_ / "wide.pt", options); });
    EXPECT_NE(msg.find("fc.weight"), std::string::npos) << msg;
    EXPECT_NE(msg.find("[3, 4]"), std::string::npos) << msg;
    // "scale" and "offset" (earlier in the file, same shape) were not copied either.
    ExpectUnchanged(*narrow, before);
  }

  Tiny doubled(3);
  doubled->to(torch::kDouble);
  const auto before_double = Snapshot(*doubled);
  const std::string msg =
      InvalidArgumentMessage([&] { LoadStateDict(*doubled, dir_ / "wide.pt"); });
  EXPECT_NE(msg.find("scale"), std::string::npos) << msg;
  EXPECT_NE(msg.find("dtype"), std::string::npos) << msg;
  ExpectUnchanged(*doubled, before_double);
}

TEST_F(StateDictTest, IgnorePrefixesSkipTheTemplateLayer) {
  torch::manual_seed(18);
  LogoNavNet a(NetConfig::For(NetSize::kSmall));
  torch::manual_seed(19);
  LogoNavNet b(NetConfig::For(NetSize::kSmall));
  SaveStateDict(*a, dir_ / "a.pt");
  LoadOptions options;
  options.ignore_prefixes = {"decoder.sa_layer."};
  const LoadReport r = LoadStateDict(*b, dir_ / "a.pt", options);
  EXPECT_EQ(r.ignored.size(), 12u);
  EXPECT_TRUE(r.missing.empty());
  EXPECT_TRUE(r.unexpected.empty());
  for (const auto& [name, t] : StateDict(*b)) {
    torch::Tensor ta;
    for (const auto& [name_a, t_a] : StateDict(*a)) {
      if (name_a == name) ta = t_a;
    }
    const bool ignored = name.rfind("decoder.sa_layer.", 0) == 0;
    // Ignored entries keep b's own values (random init: they differ from a's except the
    // deterministically initialised ones, e.g. LayerNorm's ones and zeros).
    if (ignored && name.find("norm") == std::string::npos &&
        name.find("in_proj_bias") == std::string::npos &&
        name.find("out_proj.bias") == std::string::npos) {
      EXPECT_FALSE(torch::equal(t, ta)) << name;
    }
    if (!ignored) {
      EXPECT_TRUE(torch::equal(t, ta)) << name;
    }
  }

  // A file that lacks the ignored entries loads strictly too: they are not "missing".
  Tiny plain(3, false), with_extra(3, true);
  SaveStateDict(*plain, dir_ / "plain.pt");
  LoadOptions ignore_extra;
  ignore_extra.ignore_prefixes = {"extra."};
  const LoadReport r2 = LoadStateDict(*with_extra, dir_ / "plain.pt", ignore_extra);
  EXPECT_TRUE(r2.missing.empty());
  EXPECT_TRUE(r2.ignored.empty());
  EXPECT_EQ(r2.loaded.size(), 9u);
}

// The fixture the script make_pytorch_fixture.py wrote with PyTorch's own torch.save.
struct FixtureEncoderImpl : torch::nn::Module {
  FixtureEncoderImpl() {
    register_module("_conv_stem",
                    torch::nn::Conv2d(torch::nn::Conv2dOptions(3, 32, 3).bias(false)));
    register_module("_bn0", torch::nn::BatchNorm2d(32));
  }
};
struct FixturePosImpl : torch::nn::Module {
  FixturePosImpl() { register_buffer("pos_enc", torch::zeros({1, 7, 128})); }
};
struct FixtureDecoderImpl : torch::nn::Module {
  FixtureDecoderImpl() {
    register_module("positional_encoding", std::make_shared<FixturePosImpl>());
  }
};
struct FixtureImpl : torch::nn::Module {
  FixtureImpl() {
    register_module("obs_encoder", std::make_shared<FixtureEncoderImpl>());
    register_module("decoder", std::make_shared<FixtureDecoderImpl>());
  }
};

TEST_F(StateDictTest, ReadsAFileThatPyTorchWrote) {
  const fs::path fixture = ERZ_NAV_TEST_DATA "/pytorch_saved_fixture.pt";
  FixtureImpl m;
  const LoadReport r = LoadStateDict(m, fixture);  // strict: every name matches
  EXPECT_EQ(r.loaded.size(), 7u);
  std::map<std::string, torch::Tensor> sd;
  for (const auto& [name, t] : StateDict(m)) sd[name] = t;
  const torch::Tensor a = torch::arange(32, torch::kFloat);
  EXPECT_TRUE(torch::equal(sd["obs_encoder._conv_stem.weight"],
                           (torch::arange(864, torch::kFloat) / 864 - 0.5).reshape({32, 3, 3, 3})));
  EXPECT_TRUE(torch::equal(sd["obs_encoder._bn0.weight"], 1 + a / 100));
  EXPECT_TRUE(torch::equal(sd["obs_encoder._bn0.bias"], -a / 50));
  EXPECT_TRUE(torch::equal(sd["obs_encoder._bn0.running_mean"], a / 10));
  EXPECT_TRUE(torch::equal(sd["obs_encoder._bn0.running_var"], 1 + a / 5));
  EXPECT_EQ(sd["obs_encoder._bn0.num_batches_tracked"].item<int64_t>(), 4242);

  // PyTorch's positional encoding equals ours (a small LogoNav's, [1, 7, 128]); the other
  // entries are unexpected there.
  torch::manual_seed(20);
  LogoNavNet net(NetConfig::For(NetSize::kSmall));
  torch::Tensor ours;
  for (const auto& [name, t] : StateDict(*net)) {
    if (name == "decoder.positional_encoding.pos_enc") ours = t.clone();
  }
  ASSERT_TRUE(ours.defined());
  LoadOptions lenient;
  lenient.strict = false;
  const LoadReport r2 = LoadStateDict(*net, fixture, lenient);
  EXPECT_EQ(r2.loaded, std::vector<std::string>{"decoder.positional_encoding.pos_enc"});
  EXPECT_EQ(r2.unexpected.size(), 6u);
  EXPECT_GT(r2.missing.size(), 50u);
  EXPECT_TRUE(torch::allclose(sd["decoder.positional_encoding.pos_enc"], ours, 0, 1e-6));
  EXPECT_GT(ours.abs().sum().item<double>(), 100);  // not all zeros
}

TEST_F(StateDictTest, BadFilesThrowClearErrors) {
  Tiny tiny;
  EXPECT_THROW(LoadStateDict(*tiny, dir_ / "absent.pt"), std::runtime_error);
  {
    std::ofstream out(dir_ / "garbage.pt", std::ios::binary);
    out << "not a state dict at all";
  }
  EXPECT_THROW(LoadStateDict(*tiny, dir_ / "garbage.pt"), std::invalid_argument);
  {
    std::ofstream out(dir_ / "legacy.pt", std::ios::binary);
    out << "\x80\x02"
        << "legacy";
  }
  const std::string legacy = InvalidArgumentMessage([&] { ReadStateDict(dir_ / "legacy.pt"); });
  EXPECT_NE(legacy.find("legacy"), std::string::npos) << legacy;

  // Truncations of a valid file at several points never crash and never half-load.
  SaveStateDict(*tiny, dir_ / "good.pt");
  std::string bytes;
  {
    std::ifstream in(dir_ / "good.pt", std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  for (size_t cut : {size_t{10}, bytes.size() / 3, bytes.size() / 2, bytes.size() - 30}) {
    {
      std::ofstream out(dir_ / "cut.pt", std::ios::binary);
      out.write(bytes.data(), static_cast<std::streamsize>(cut));
    }
    EXPECT_THROW(ReadStateDict(dir_ / "cut.pt"), std::invalid_argument) << cut;
  }

  // A torch::pickle_save dict whose value is not a tensor.
  c10::impl::GenericDict not_tensors(c10::StringType::get(), c10::IntType::get());
  not_tensors.insert("steps", int64_t{3});
  const std::vector<char> pickled = torch::pickle_save(not_tensors);
  {
    std::ofstream out(dir_ / "ints.pt", std::ios::binary);
    out.write(pickled.data(), static_cast<std::streamsize>(pickled.size()));
  }
  const std::string msg = InvalidArgumentMessage([&] { ReadStateDict(dir_ / "ints.pt"); });
  EXPECT_NE(msg.find("steps"), std::string::npos) << msg;

  // torch::pickle_save's dict of tensors (restore_type_tag wrapper) is read too.
  c10::Dict<std::string, at::Tensor> tensors;
  tensors.insert("x", torch::arange(5));
  const std::vector<char> saved = torch::pickle_save(tensors);
  {
    std::ofstream out(dir_ / "pickle_save.pt", std::ios::binary);
    out.write(saved.data(), static_cast<std::streamsize>(saved.size()));
  }
  const auto read = ReadStateDict(dir_ / "pickle_save.pt");
  ASSERT_EQ(read.size(), 1u);
  EXPECT_TRUE(torch::equal(read[0].second, torch::arange(5)));

  EXPECT_THROW(SaveStateDict(*tiny, dir_ / "no_such_dir" / "x.pt"), std::runtime_error);
}

}  // namespace
}  // namespace erz::nav
