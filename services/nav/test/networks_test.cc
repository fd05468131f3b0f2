#include "nav/networks.h"

#include <gtest/gtest.h>

#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <regex>
#include <set>
#include <string>

#include "nav/state_dict.h"

namespace erz::nav {
namespace {

nlohmann::json Release() {
  std::ifstream in(ERZ_NAV_TEST_DATA "/release-state-dicts.json");
  EXPECT_TRUE(in.good());
  return nlohmann::json::parse(in);
}

std::string DtypeName(const torch::Tensor& t) {
  switch (t.scalar_type()) {
    case torch::kFloat:
      return "torch.float32";
    case torch::kLong:
      return "torch.int64";
    default:
      return std::string(c10::toString(t.scalar_type()));
  }
}

// Every entry's name, shape and dtype equals the release's; same order; parameter counts equal.
void ExpectMatchesRelease(const torch::nn::Module& net, const nlohmann::json& release) {
  const auto ours = StateDict(net);
  std::map<std::string, std::pair<std::vector<int64_t>, std::string>> theirs;
  std::vector<std::string> their_order;
  for (const auto& e : release["state_dict"]) {
    theirs[e[0].get<std::string>()] = {e[1].get<std::vector<int64_t>>(), e[2].get<std::string>()};
    their_order.push_back(e[0].get<std::string>());
  }
  std::set<std::string> seen;
  for (const auto& [name, tensor] : ours) {
    seen.insert(name);
    auto it = theirs.find(name);
    if (it == theirs.end()) {
      ADD_FAILURE() << "not in the release: " << name;
      continue;
    }
    EXPECT_EQ(tensor.sizes().vec(), it->second.first) << name;
    EXPECT_EQ(DtypeName(tensor), it->second.second) << name;
  }
  for (const auto& name : their_order) EXPECT_TRUE(seen.count(name)) << "missing: " << name;
  EXPECT_EQ(ours.size(), release["n_state_dict_entries"].get<size_t>());
  std::vector<std::string> our_order;
  for (const auto& e : ours) our_order.push_back(e.first);
  EXPECT_EQ(our_order, their_order) << "state_dict order differs from the release";

  EXPECT_EQ(CountParameters(net), release["n_params"].get<int64_t>());
  // Per top-level child, and the unused parts, as the release counts them.
  std::map<std::string, int64_t> by_prefix;
  for (const auto& p : net.named_parameters()) {
    const std::string& name = p.key();
    by_prefix[name.substr(0, name.find('.'))] += p.value().numel();
    for (const auto& [prefix, n] : release["n_params_unused_in_forward"].items()) {
      if (name.rfind(prefix, 0) == 0) by_prefix[prefix] += p.value().numel();
    }
  }
  for (const auto& [child, n] : release["n_params_by_child"].items()) {
    EXPECT_EQ(by_prefix[child], n.get<int64_t>()) << child;
  }
  for (const auto& [prefix, n] : release["n_params_unused_in_forward"].items()) {
    EXPECT_EQ(by_prefix[prefix], n.get<int64_t>()) << prefix;
  }
}

TEST(NetworksTest, SizeNamesAndConfigJson) {
  EXPECT_EQ(ParseNetSize("small"), NetSize::kSmall);
  EXPECT_EQ(ParseNetSize("paper"), NetSize::kPaper);
  EXPECT_EQ(NetSizeName(NetSize::kPaper), "paper");
  EXPECT_THROW(ParseNetSize("huge"), std::invalid_argument);

  const NetConfig paper = NetConfig::For(NetSize::kPaper);
  EXPECT_EQ(paper.d_model, 1024);
  EXPECT_EQ(paper.feed_forward, 4096);
  EXPECT_EQ(paper.encoder_features, 1280);
  NetConfig c = NetConfig::For(NetSize::kSmall);
  c.d_model = 64;
  c.dropout = 0.25;
  nlohmann::json j = c.ToJson();
  j["input_shapes"] = {1, 2};  // unknown keys (a manifest's) are ignored
  const NetConfig back = NetConfig::FromJson(j);
  EXPECT_EQ(back.ToJson(), c.ToJson());
  EXPECT_EQ(NetConfig::FromJson({{"size", "paper"}}).ToJson(), paper.ToJson());

  EXPECT_THROW(NetConfig::FromJson({{"d_model", "big"}}), std::invalid_argument);
  EXPECT_THROW(NetConfig::FromJson({{"d_model", 130}}), std::invalid_argument);  // 4 heads
  EXPECT_THROW(NetConfig::FromJson({{"dropout", 1.0}}), std::invalid_argument);
  EXPECT_THROW(NetConfig::FromJson({{"size", "paper"}, {"encoder_features", 128}}),
               std::invalid_argument);
  EXPECT_THROW(NetConfig::FromJson(nlohmann::json::array()), std::invalid_argument);
  try {
    NetConfig::FromJson({{"layers", 0}});
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("layers"), std::string::npos) << e.what();
  }
  NetConfig bad;
  bad.heads = 3;
  EXPECT_THROW(MbraNet{bad}, std::invalid_argument);
}

TEST(NetworksTest, NormalizeImagesPerChannelGroup) {
  torch::Tensor x = torch::full({2, 6, 4, 4}, 0.5);
  x.index_put_({1, 4}, 1.0);
  torch::Tensor y = NormalizeImages(x);
  const double mean[] = {0.485, 0.456, 0.406}, stdv[] = {0.229, 0.224, 0.225};
  for (int c = 0; c < 6; ++c) {
    EXPECT_NEAR(y[0][c][2][3].item<double>(), (0.5 - mean[c % 3]) / stdv[c % 3], 1e-6) << c;
  }
  EXPECT_NEAR(y[1][4][0][0].item<double>(), (1.0 - mean[1]) / stdv[1], 1e-6);
  EXPECT_THROW(NormalizeImages(torch::zeros({2, 4, 4, 4})), std::invalid_argument);
  EXPECT_THROW(NormalizeImages(torch::zeros({6, 4, 4})), std::invalid_argument);
  EXPECT_THROW(NormalizeImages(torch::zeros({1, 3, 4, 4}, torch::kByte)), std::invalid_argument);
}

// TF-"same" pads as the release lists them (computed for 224 px), and equal at 96 px.
TEST(NetworksTest, EfficientNetPaddingsMatchRelease) {
  const nlohmann::json facts = Release()["shared_facts"]["efficientnet_b0"];
  auto parse = [](const std::string& s) {
    std::smatch m;
    EXPECT_TRUE(std::regex_match(s, m, std::regex(R"(ZeroPad2d\(\((\d), (\d), (\d), (\d)\)\))")))
        << s;
    return std::array<int, 4>{std::stoi(m[1]), std::stoi(m[2]), std::stoi(m[3]), std::stoi(m[4])};
  };
  const auto pads = internal::EfficientNetB0Paddings(224);
  ASSERT_EQ(pads.size(), 17u);
  EXPECT_EQ(pads[0], parse(facts["stem_padding"]));
  const auto& blocks = facts["depthwise_paddings_per_block"];
  ASSERT_EQ(blocks.size(), 16u);
  for (size_t i = 0; i < 16; ++i) EXPECT_EQ(pads[i + 1], parse(blocks[i])) << "block " << i;
  EXPECT_EQ(internal::EfficientNetB0Paddings(96), pads);
}

// The ATen operators that `run` calls on this thread (libtorch's RecordFunction observer), to
// tell which path a forward pass took.
std::set<std::string> OpsRun(const std::function<void()>& run) {
  static thread_local std::set<std::string>* sink = nullptr;
  std::set<std::string> names;
  sink = &names;
  const at::CallbackHandle handle = at::addThreadLocalCallback(
      at::RecordFunctionCallback([](const at::RecordFunction& fn)
                                     -> std::unique_ptr<at::ObserverContext> {
        if (sink != nullptr) sink->insert(fn.name());
        return nullptr;
      }).scopes({at::RecordScope::FUNCTION}));
  run();
  at::removeCallback(handle);
  sink = nullptr;
  return names;
}

// Running statistics and affine parameters away from their initial values, so that eval-mode
// batch norm is not the identity and folding it into the convolutions does work.
void RandomizeBatchNorms(torch::nn::Module& net) {
  torch::NoGradGuard no_grad;
  for (auto& b : net.named_buffers()) {
    if (b.key().ends_with("running_mean")) b.value().uniform_(-0.2, 0.2);
    if (b.key().ends_with("running_var")) b.value().uniform_(0.5, 1.5);
  }
  for (auto& p : net.named_parameters()) {
    const std::string& name = p.key();
    const bool norm = name.find("bn") != std::string::npos;
    if (norm && name.ends_with(".weight")) p.value().uniform_(0.8, 1.2);
    if (norm && name.ends_with(".bias")) p.value().uniform_(-0.1, 0.1);
  }
}

// Inference (eval mode, no gradients) takes the shortcuts: batch norm folded into the
// convolutions, the encoder layers on our CPU kernels (inference_kernels.h: the attention in one
// pass, and for inputs of a few tokens in all (`few_rows`) the linear layers too), not
// PyTorch's fused layer (its GPU path). Eval mode with gradients recorded runs op by op on
// torch's ops; both give the same outputs within 1e-5.
void ExpectShortcutsEqualOpByOp(const std::function<torch::Tensor()>& forward,
                                bool few_rows = false) {
  torch::Tensor reference;
  const std::set<std::string> op_by_op = OpsRun([&] { reference = forward().detach(); });
  EXPECT_TRUE(op_by_op.count("aten::batch_norm"));
  EXPECT_FALSE(op_by_op.count("aten::_transformer_encoder_layer_fwd"));
  EXPECT_FALSE(op_by_op.count("erz::self_attention"));
  EXPECT_FALSE(op_by_op.count("erz::few_rows_linear"));
  torch::Tensor fast;
  const std::set<std::string> shortcuts = OpsRun([&] {
    c10::InferenceMode inference;
    fast = forward();
  });
  EXPECT_FALSE(shortcuts.count("aten::batch_norm"));
  EXPECT_FALSE(shortcuts.count("aten::_transformer_encoder_layer_fwd"));
  EXPECT_TRUE(shortcuts.count("erz::self_attention"));
  // (The output layers, a batch's rows, take the few-rows kernel at batches up to 16.)
  if (few_rows) {
    EXPECT_TRUE(shortcuts.count("erz::few_rows_linear"));
  }
  EXPECT_LT((fast - reference).abs().max().item<double>(), 1e-5);
}

class PaperNetworksTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { release_ = new nlohmann::json(Release()); }
  static void TearDownTestSuite() {
    delete release_;
    release_ = nullptr;
  }
  static nlohmann::json* release_;
};
nlohmann::json* PaperNetworksTest::release_ = nullptr;

TEST_F(PaperNetworksTest, MbraStateDictIsTheRelease) {
  torch::manual_seed(1);
  MbraNet net(NetConfig::For(NetSize::kPaper));
  EXPECT_EQ(CountParameters(*net), 98510409);
  ExpectMatchesRelease(*net, (*release_)["mbra"]);
}

TEST_F(PaperNetworksTest, LogoNavStateDictIsTheReleaseAndRunsAtBatchOneShortcutsAsOpByOp) {
  torch::manual_seed(1);
  LogoNavNet net(NetConfig::For(NetSize::kPaper));
  EXPECT_EQ(CountParameters(*net), 77234276);
  ExpectMatchesRelease(*net, (*release_)["logonav"]);

  net->eval();
  RandomizeBatchNorms(*net);
  torch::Tensor obs = NormalizeImages(torch::rand({1, 18, 96, 96}));
  const torch::Tensor goal = torch::tensor({{8.0f, -4.0f, 0.6f, 0.8f}});
  // EfficientNet-B0's folded batch norms, "same" paddings and strides as the unfused layers; at
  // batch 1 (7 tokens) the decoder's layers on the few-rows kernel as torch's linear.
  ExpectShortcutsEqualOpByOp([&] { return net->raw_actions(obs, goal); }, /*few_rows=*/true);
  torch::NoGradGuard no_grad;
  torch::Tensor out = net->forward(obs, goal);
  ASSERT_EQ(out.sizes().vec(), (std::vector<int64_t>{1, 8, 4}));
  EXPECT_TRUE(torch::isfinite(out).all().item<bool>());
  torch::Tensor norm2 = out.select(2, 2).square() + out.select(2, 3).square();
  EXPECT_TRUE(torch::allclose(norm2, torch::ones_like(norm2), 1e-5, 1e-5));
}

struct SmallInputs {
  torch::Tensor obs, goal_img, robot_size, delay, vel_past, goal_pose;
};
SmallInputs RandomInputs(int64_t b) {
  SmallInputs in;
  in.obs = NormalizeImages(torch::rand({b, 18, 96, 96}));
  in.goal_img = NormalizeImages(torch::rand({b, 3, 96, 96}));
  in.robot_size = torch::rand({b, 1, 1});
  in.delay = torch::randint(0, 5, {b, 1, 1}).to(torch::kFloat);
  in.vel_past = torch::rand({b, 12, 1});
  in.goal_pose = torch::randn({b, 4}) * 4;
  return in;
}

TEST(SmallNetworksTest, MbraShapesAndRanges) {
  torch::manual_seed(3);
  MbraNet net(NetConfig::For(NetSize::kSmall));
  const SmallInputs in = RandomInputs(3);
  for (bool training : {true, false}) {
    net->train(training);
    torch::NoGradGuard no_grad;
    MbraOutput out = net->forward(in.obs, in.goal_img, in.robot_size, in.delay, in.vel_past);
    ASSERT_EQ(out.v.sizes().vec(), (std::vector<int64_t>{3, 8}));
    ASSERT_EQ(out.w.sizes().vec(), (std::vector<int64_t>{3, 8}));
    ASSERT_EQ(out.dist.sizes().vec(), (std::vector<int64_t>{3, 1}));
    EXPECT_GE(out.v.min().item<double>(), 0.0);
    EXPECT_LE(out.v.max().item<double>(), kMaxLinearMps);
    EXPECT_GE(out.w.min().item<double>(), -kMaxAngularRps);
    EXPECT_LE(out.w.max().item<double>(), kMaxAngularRps);
    EXPECT_GT(out.v.std().item<double>(), 0.0);  // not a constant output
  }
  // Eval mode is deterministic; a different goal changes the commands.
  torch::NoGradGuard no_grad;
  auto a = net->forward(in.obs, in.goal_img, in.robot_size, in.delay, in.vel_past);
  auto b = net->forward(in.obs, in.goal_img, in.robot_size, in.delay, in.vel_past);
  EXPECT_TRUE(torch::equal(a.v, b.v));
  auto c = net->forward(in.obs, in.goal_img.flip(3), in.robot_size, in.delay, in.vel_past);
  EXPECT_FALSE(torch::equal(a.v, c.v));
}

TEST(SmallNetworksTest, LogoNavShapesNormalizedHeadingsAndCumulativeSums) {
  torch::manual_seed(4);
  LogoNavNet net(NetConfig::For(NetSize::kSmall));
  net->eval();
  const SmallInputs in = RandomInputs(2);
  torch::NoGradGuard no_grad;
  torch::Tensor out = net->forward(in.obs, in.goal_pose);
  ASSERT_EQ(out.sizes().vec(), (std::vector<int64_t>{2, 8, 4}));
  torch::Tensor norm2 = out.select(2, 2).square() + out.select(2, 3).square();
  EXPECT_TRUE(torch::allclose(norm2, torch::ones_like(norm2), 1e-5, 1e-5));

  torch::Tensor raw = net->raw_actions(in.obs, in.goal_pose);
  ASSERT_EQ(raw.sizes().vec(), (std::vector<int64_t>{2, 8, 4}));
  EXPECT_TRUE(torch::allclose(out, LogoNavActionsFromRaw(raw)));
  // Waypoint k is the sum of the first k + 1 raw steps; headings are the raw (c, s) directions.
  for (int k = 0; k < 8; ++k) {
    torch::Tensor sum = raw.slice(1, 0, k + 1).slice(2, 0, 2).sum(1);
    EXPECT_TRUE(torch::allclose(out.select(1, k).slice(1, 0, 2), sum, 1e-5, 1e-6)) << k;
  }
  torch::Tensor cs = raw.slice(2, 2, 4);
  EXPECT_TRUE(torch::allclose(out.slice(2, 2, 4) * cs.norm(2, -1, true), cs, 1e-5, 1e-6));

  // By hand: steps (1, 0), (0, 2) -> waypoints (1, 0), (1, 2); heading (3, 4) -> (0.6, 0.8).
  torch::Tensor hand = torch::tensor({1.f, 0.f, 3.f, 4.f, 0.f, 2.f, 0.f, -2.f}).view({1, 2, 4});
  torch::Tensor want = torch::tensor({1.f, 0.f, .6f, .8f, 1.f, 2.f, 0.f, -1.f}).view({1, 2, 4});
  EXPECT_TRUE(torch::allclose(LogoNavActionsFromRaw(hand), want));
  EXPECT_THROW(LogoNavActionsFromRaw(torch::zeros({1, 8, 3})), std::invalid_argument);
}

TEST(SmallNetworksTest, InferenceShortcutsEqualOpByOpAndFollowNewWeights) {
  torch::manual_seed(8);
  MbraNet mbra(NetConfig::For(NetSize::kSmall));
  LogoNavNet logonav(NetConfig::For(NetSize::kSmall));
  RandomizeBatchNorms(*mbra);
  RandomizeBatchNorms(*logonav);
  mbra->eval();
  logonav->eval();
  const SmallInputs in = RandomInputs(3);
  auto mbra_out = [&] {
    const MbraOutput o = mbra->forward(in.obs, in.goal_img, in.robot_size, in.delay, in.vel_past);
    return torch::cat({o.v, o.w, o.dist}, 1);
  };
  ExpectShortcutsEqualOpByOp(mbra_out);
  ExpectShortcutsEqualOpByOp([&] { return logonav->raw_actions(in.obs, in.goal_pose); });
  // The folded weights follow in-place writes (a state dict loaded, an optimizer step): no
  // stale fold.
  {
    torch::NoGradGuard no_grad;
    for (auto& b : mbra->named_buffers()) {
      if (b.key().ends_with("running_var")) b.value().mul_(2.0);
    }
    for (auto& p : mbra->named_parameters()) {
      if (p.key().ends_with("conv0.weight")) p.value().neg_();
    }
  }
  ExpectShortcutsEqualOpByOp(mbra_out);
  // Training mode never takes them (batch statistics, dropout).
  mbra->train();
  const std::set<std::string> training = OpsRun([&] {
    torch::NoGradGuard no_grad;
    mbra_out();
  });
  EXPECT_TRUE(training.count("aten::batch_norm"));
  EXPECT_FALSE(training.count("aten::_transformer_encoder_layer_fwd"));
}

// MBRA small's context frames may come pooled already: the same tokens as from 96 x 96; the
// newest role and a model without half-resolution context take 96 x 96 only.
TEST(SmallNetworksTest, ContextTokensFromHalfResolutionFramesEqualThoseFromFullFrames) {
  torch::manual_seed(9);
  MbraNet mbra(NetConfig::For(NetSize::kSmall));
  mbra->eval();
  c10::InferenceMode inference;
  const torch::Tensor frames = torch::randn({4, 3, 96, 96});
  const torch::Tensor half = torch::avg_pool2d(frames, 2);
  ASSERT_TRUE(mbra->RolesDiffer());
  EXPECT_LE((mbra->ObsTokens(half, FrameRole::kContext) -
             mbra->ObsTokens(frames, FrameRole::kContext))
                .abs()
                .max()
                .item<double>(),
            1e-6);
  EXPECT_THROW(mbra->ObsTokens(half, FrameRole::kNewest), std::invalid_argument);
  NetConfig same_roles = NetConfig::For(NetSize::kSmall);
  same_roles.half_res_context = false;
  MbraNet full(same_roles);
  full->eval();
  EXPECT_THROW(full->ObsTokens(half, FrameRole::kContext), std::invalid_argument);
}

// Every parameter the forward pass uses gets a gradient; the release's unused template layer
// decoder.sa_layer gets none.
template <typename Net, typename Loss>
void ExpectGradients(Net& net, Loss loss) {
  net->train();
  net->zero_grad();
  loss().backward();
  int checked = 0;
  for (const auto& p : net->named_parameters()) {
    const bool unused = p.key().rfind("decoder.sa_layer.", 0) == 0;
    const torch::Tensor& g = p.value().grad();
    if (unused) {
      EXPECT_TRUE(!g.defined() || g.abs().sum().item<double>() == 0) << p.key();
    } else {
      ASSERT_TRUE(g.defined()) << p.key();
      EXPECT_GT(g.abs().sum().item<double>(), 0) << p.key();
      ++checked;
    }
  }
  EXPECT_GT(checked, 40);
}

TEST(SmallNetworksTest, BackwardReachesEveryUsedParameter) {
  torch::manual_seed(5);
  const SmallInputs in = RandomInputs(2);
  MbraNet mbra(NetConfig::For(NetSize::kSmall));
  ExpectGradients(mbra, [&] {
    auto out = mbra->forward(in.obs, in.goal_img, in.robot_size, in.delay, in.vel_past);
    return (out.v * torch::randn_like(out.v)).sum() + (out.w * torch::randn_like(out.w)).sum() +
           out.dist.sum();
  });
  LogoNavNet logonav(NetConfig::For(NetSize::kSmall));
  ExpectGradients(logonav, [&] {
    auto out = logonav->forward(in.obs, in.goal_pose);
    return (out * torch::randn_like(out)).sum();
  });
}

TEST(SmallNetworksTest, EncoderLayersStartAsCopiesOfTheTemplate) {
  torch::manual_seed(6);
  LogoNavNet net(NetConfig::For(NetSize::kSmall));
  std::map<std::string, torch::Tensor> sd;
  for (auto& [name, t] : StateDict(*net)) sd[name] = t;
  const std::string prefix = "decoder.sa_layer.";
  int compared = 0;
  for (const auto& [name, t] : sd) {
    if (name.rfind(prefix, 0) != 0) continue;
    for (int layer = 0; layer < 4; ++layer) {
      const std::string copy =
          "decoder.sa_decoder.layers." + std::to_string(layer) + "." + name.substr(prefix.size());
      ASSERT_TRUE(sd.count(copy)) << copy;
      EXPECT_TRUE(torch::equal(sd[copy], t)) << copy;
      ++compared;
    }
  }
  EXPECT_EQ(compared, 4 * 12);
  // Distinct tensors, not shared ones: training one layer leaves the others.
  EXPECT_NE(sd["decoder.sa_decoder.layers.0.linear1.weight"].data_ptr(),
            sd["decoder.sa_decoder.layers.1.linear1.weight"].data_ptr());
}

template <typename Fn>
void ExpectInvalidNaming(Fn fn, const std::string& what) {
  try {
    fn();
    ADD_FAILURE() << "no exception; expected one naming " << what;
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(what), std::string::npos) << e.what();
  }
}

TEST(SmallNetworksTest, BadInputShapesThrowNamingTheInput) {
  torch::manual_seed(7);
  MbraNet mbra(NetConfig::For(NetSize::kSmall));
  LogoNavNet logonav(NetConfig::For(NetSize::kSmall));
  mbra->eval();
  logonav->eval();
  const SmallInputs in = RandomInputs(2);
  torch::NoGradGuard no_grad;
  auto m = [&](auto obs, auto goal, auto size, auto delay, auto vel) {
    return [=, &mbra] { mbra->forward(obs, goal, size, delay, vel); };
  };
  ExpectInvalidNaming(
      m(torch::rand({2, 18, 64, 64}), in.goal_img, in.robot_size, in.delay, in.vel_past), "obs");
  ExpectInvalidNaming(m(in.obs, torch::rand({2, 6, 96, 96}), in.robot_size, in.delay, in.vel_past),
                      "goal_img");
  ExpectInvalidNaming(m(in.obs, in.goal_img, torch::rand({2, 1}), in.delay, in.vel_past),
                      "robot_size");
  ExpectInvalidNaming(m(in.obs, in.goal_img, in.robot_size, torch::rand({3, 1, 1}), in.vel_past),
                      "delay");
  ExpectInvalidNaming(m(in.obs, in.goal_img, in.robot_size, in.delay, torch::rand({2, 6, 1})),
                      "vel_past");
  ExpectInvalidNaming(m(in.obs, in.goal_img, in.robot_size, in.delay, torch::Tensor()), "vel_past");
  ExpectInvalidNaming(m(in.obs.to(torch::kLong), in.goal_img, in.robot_size, in.delay, in.vel_past),
                      "obs");
  ExpectInvalidNaming([&] { logonav->forward(in.obs, torch::rand({2, 3})); }, "goal_pose");
  ExpectInvalidNaming([&] { logonav->forward(in.obs, torch::rand({1, 4})); }, "goal_pose");
  ExpectInvalidNaming([&] { logonav->forward(in.obs.slice(1, 0, 15), in.goal_pose); }, "obs");
}

}  // namespace
}  // namespace erz::nav
