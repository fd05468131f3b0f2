#include "../src/inference_kernels.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

namespace erz::nav::internal {
namespace {

std::string IsaName(FewRowsIsa isa) {
  switch (isa) {
    case FewRowsIsa::kAvx512:
      return "avx512";
    case FewRowsIsa::kAvx2:
      return "avx2";
    case FewRowsIsa::kPlain:
      break;
  }
  return "plain";
}

// Every instruction set this CPU has, on shapes that exercise each remainder: odd and even
// rows (the 2-row input blocks), odd output counts (the 2-row weight blocks), a k that is not a
// multiple of the vector width (the scalar tail), several 16-row chunks with a partial last one
// (the prefetch of the next chunk), with and without a bias. Each against torch::linear in
// double precision.
TEST(FewRowsLinearTest, EqualsTorchLinearForEveryInstructionSetAndShape) {
  torch::manual_seed(3);
  struct Shape {
    std::int64_t m, k, n;
  };
  const std::vector<Shape> shapes = {{1, 1, 1},    {1, 7, 3},     {2, 16, 2},    {3, 17, 5},
                                     {7, 1024, 37}, {8, 100, 64}, {16, 33, 49}, {5, 4096, 18}};
  int isas = 0;
  for (FewRowsIsa isa : {FewRowsIsa::kPlain, FewRowsIsa::kAvx2, FewRowsIsa::kAvx512}) {
    if (!FewRowsIsaSupported(isa)) continue;
    ++isas;
    for (const Shape& s : shapes) {
      for (bool with_bias : {true, false}) {
        SCOPED_TRACE(IsaName(isa) + " m " + std::to_string(s.m) + " k " + std::to_string(s.k) +
                     " n " + std::to_string(s.n) + (with_bias ? " bias" : " no bias"));
        const torch::Tensor x = torch::randn({s.m, s.k});
        const torch::Tensor w = torch::randn({s.n, s.k});
        const torch::Tensor b = with_bias ? torch::randn({s.n}) : torch::Tensor();
        torch::Tensor y = torch::full({s.m, s.n}, 1e30f);  // every element must be written
        FewRowsLinearWith(isa, x.data_ptr<float>(), s.m, s.k, w.data_ptr<float>(), s.n,
                          with_bias ? b.data_ptr<float>() : nullptr, y.data_ptr<float>());
        const torch::Tensor want = torch::linear(x.to(torch::kDouble), w.to(torch::kDouble),
                                                 with_bias ? b.to(torch::kDouble) : b);
        // float sums of k products of unit normals: error ~ sqrt(k) * 1e-7 relative to sqrt(k)
        EXPECT_LT((y.to(torch::kDouble) - want).abs().max().item<double>(),
                  2e-6 * static_cast<double>(s.k));
      }
    }
  }
  EXPECT_GE(isas, 1);
}

TEST(FewRowsLinearTest, AppliesOnlyWithoutAutogradToFewDenseFloatRows) {
  const torch::Tensor w = torch::randn({4, 8}), b = torch::randn({4});
  {
    torch::NoGradGuard no_grad;
    EXPECT_TRUE(FewRowsLinearApplies(torch::randn({2, 7, 8}), w, b));  // 14 rows
    EXPECT_TRUE(FewRowsLinearApplies(torch::randn({16, 8}), w, torch::Tensor()));
    EXPECT_FALSE(FewRowsLinearApplies(torch::randn({17, 8}), w, b));
    EXPECT_FALSE(FewRowsLinearApplies(torch::randn({2, 9}), w, b));  // k differs
    EXPECT_FALSE(FewRowsLinearApplies(torch::randn({2, 8}, torch::kDouble), w, b));
    EXPECT_FALSE(FewRowsLinearApplies(torch::randn({2, 8}), w.t().contiguous().t(), b));
    EXPECT_FALSE(FewRowsLinearApplies(torch::randn({2, 8}), w, torch::randn({5})));
    // x need not be dense: it is made contiguous.
    const torch::Tensor strided = torch::randn({8, 2}).t();
    ASSERT_TRUE(FewRowsLinearApplies(strided, w, b));
    EXPECT_TRUE(torch::allclose(FewRowsLinear(strided, w, b), torch::linear(strided, w, b),
                                1e-5, 1e-5));
    EXPECT_EQ(FewRowsLinear(torch::randn({2, 3, 8}), w, b).sizes().vec(),
              (std::vector<std::int64_t>{2, 3, 4}));
    EXPECT_EQ(FewRowsLinear(torch::randn({0, 8}), w, b).sizes().vec(),  // an empty batch
              (std::vector<std::int64_t>{0, 4}));
  }
  // With autograd on parameters that need gradients: torch's linear, which records them.
  const torch::Tensor trained = torch::randn({4, 8}).requires_grad_();
  EXPECT_FALSE(FewRowsLinearApplies(torch::randn({2, 8}), trained, b));
  const torch::Tensor y = Linear(torch::randn({2, 8}), trained, b);
  EXPECT_TRUE(y.requires_grad());
}

// oneDNN's sgemm behind GemmLinear, against torch::linear in double: MBRA small's decoder
// shapes at batch 32, odd sizes, leading batch dimensions, a strided x, no bias, empty batches.
TEST(GemmLinearTest, EqualsTorchLinear) {
  torch::manual_seed(4);
  struct Shape {
    std::vector<std::int64_t> x;
    std::int64_t n;
  };
  torch::NoGradGuard no_grad;
  for (const Shape& s : std::vector<Shape>{{{256, 128}, 384},
                                           {{32, 8, 512}, 128},
                                           {{17, 3}, 5},
                                           {{1, 1}, 1},
                                           {{40, 3456}, 7}}) {
    for (bool with_bias : {true, false}) {
      const std::int64_t k = s.x.back();
      SCOPED_TRACE("rows " + std::to_string(torch::randn(s.x).numel() / k) + " k " +
                   std::to_string(k) + " n " + std::to_string(s.n) +
                   (with_bias ? " bias" : " no bias"));
      const torch::Tensor x = torch::randn(s.x), w = torch::randn({s.n, k});
      const torch::Tensor b = with_bias ? torch::randn({s.n}) : torch::Tensor();
      ASSERT_TRUE(GemmLinearApplies(x, w, b));
      const torch::Tensor got = GemmLinear(x, w, b);
      const torch::Tensor want = torch::linear(x.to(torch::kDouble), w.to(torch::kDouble),
                                               with_bias ? b.to(torch::kDouble) : b);
      ASSERT_EQ(got.sizes(), want.sizes());
      EXPECT_LT((got.to(torch::kDouble) - want).abs().max().item<double>(),
                2e-6 * static_cast<double>(k));
    }
  }
  const torch::Tensor w = torch::randn({4, 8}), b = torch::randn({4});
  const torch::Tensor strided = torch::randn({8, 40}).t();
  EXPECT_TRUE(torch::allclose(GemmLinear(strided, w, b), torch::linear(strided, w, b), 1e-5, 1e-5));
  EXPECT_EQ(GemmLinear(torch::randn({0, 3, 8}), w, b).sizes().vec(),
            (std::vector<std::int64_t>{0, 3, 4}));
  EXPECT_EQ(GemmLinear(torch::randn({5, 8}), torch::randn({0, 8}), torch::Tensor()).sizes().vec(),
            (std::vector<std::int64_t>{5, 0}));
  // Linear takes it beyond kFewRows rows, and keeps torch's linear where autograd records.
  const torch::Tensor many = torch::randn({kFewRows + 1, 8});
  EXPECT_TRUE(torch::allclose(Linear(many, w, b), torch::linear(many, w, b), 1e-5, 1e-5));
  EXPECT_FALSE(GemmLinearApplies(torch::randn({2, 8}, torch::kDouble), w, b));
  EXPECT_FALSE(GemmLinearApplies(torch::randn({2, 8}), w.t().contiguous().t(), b));
  torch::GradMode::set_enabled(true);
  const torch::Tensor trained = torch::randn({4, 8}).requires_grad_();
  EXPECT_FALSE(GemmLinearApplies(many, trained, b));
  EXPECT_TRUE(Linear(many, trained, b).requires_grad());
}

// Bit for bit avg_pool2d(x, 2), in both layouts, keeping the layout.
TEST(AvgPool2x2Test, EqualsAvgPool2dBitForBit) {
  torch::manual_seed(6);
  torch::NoGradGuard no_grad;
  for (const std::vector<std::int64_t>& shape :
       std::vector<std::vector<std::int64_t>>{{2, 3, 96, 96}, {1, 6, 4, 10}, {3, 5, 2, 2}}) {
    for (bool channels_last : {false, true}) {
      SCOPED_TRACE(std::to_string(shape[1]) + " channels " + std::to_string(shape[2]) + " x " +
                   std::to_string(shape[3]) + (channels_last ? " channels-last" : ""));
      torch::Tensor x = torch::randn(shape) * 3;
      if (channels_last) x = x.contiguous(torch::MemoryFormat::ChannelsLast);
      ASSERT_TRUE(AvgPool2x2Applies(x));
      const torch::Tensor got = AvgPool2x2(x);
      EXPECT_TRUE(torch::equal(got, torch::avg_pool2d(x, 2)));
      EXPECT_TRUE(got.is_contiguous(channels_last ? torch::MemoryFormat::ChannelsLast
                                                  : torch::MemoryFormat::Contiguous));
    }
  }
  EXPECT_FALSE(AvgPool2x2Applies(torch::randn({1, 3, 5, 4})));  // odd height
  EXPECT_FALSE(AvgPool2x2Applies(torch::randn({3, 4, 4})));
  EXPECT_FALSE(AvgPool2x2Applies(torch::randn({1, 4, 4, 3}).permute({0, 3, 1, 2}).transpose(2, 3)));
  EXPECT_THROW(AvgPool2x2(torch::randn({1, 3, 5, 4})), std::invalid_argument);
  torch::GradMode::set_enabled(true);
  EXPECT_FALSE(AvgPool2x2Applies(torch::randn({1, 3, 4, 4}).requires_grad_()));
}

// Against torch's own attention (the op-by-op path of networks.cc's SelfAttention): shapes of
// MBRA small (8 tokens, 4 heads of 32) and paper (7 tokens, 4 heads of 256), one token, a head
// dimension that is not a multiple of 8, and large scores (softmax's shift).
TEST(SelfAttentionTest, EqualsSoftmaxOfScaledDotProducts) {
  torch::manual_seed(5);
  struct Shape {
    std::int64_t b, t, d, heads;
    double scale;
  };
  for (const Shape& s : std::vector<Shape>{{32, 8, 128, 4, 1.0},
                                           {1, 7, 1024, 4, 1.0},
                                           {3, 1, 12, 2, 1.0},
                                           {2, 5, 15, 3, 1.0},
                                           {2, 6, 64, 4, 30.0}}) {
    SCOPED_TRACE("b " + std::to_string(s.b) + " t " + std::to_string(s.t) + " d " +
                 std::to_string(s.d) + " heads " + std::to_string(s.heads));
    const torch::Tensor qkv = torch::randn({s.b, s.t, 3 * s.d}) * s.scale;
    const std::int64_t hd = s.d / s.heads;
    const auto split = [&](int i) {
      return qkv.to(torch::kDouble)
          .slice(2, i * s.d, (i + 1) * s.d)
          .reshape({s.b, s.t, s.heads, hd})
          .transpose(1, 2);
    };
    const torch::Tensor attn =
        torch::softmax(torch::matmul(split(0), split(1).transpose(-2, -1)) / std::sqrt(hd), -1);
    const torch::Tensor want =
        torch::matmul(attn, split(2)).transpose(1, 2).reshape({s.b, s.t, s.d});
    const torch::Tensor got = SelfAttention(qkv, s.heads);
    ASSERT_EQ(got.sizes(), want.sizes());
    EXPECT_LT((got.to(torch::kDouble) - want).abs().max().item<double>(), 1e-5 * s.scale);
  }
  EXPECT_THROW(SelfAttention(torch::randn({1, 2, 10}), 2), std::invalid_argument);  // 10 % 3
  EXPECT_THROW(SelfAttention(torch::randn({1, 2, 12}), 3), std::invalid_argument);  // 4 % 3
  EXPECT_THROW(SelfAttention(torch::randn({2, 12}), 2), std::invalid_argument);
}

}  // namespace
}  // namespace erz::nav::internal
