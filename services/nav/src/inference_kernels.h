// Inference kernels for the networks' transformer layers (networks.cc), where libtorch's own
// are slow for our shapes.
//
// A linear layer y = x W' + b for inputs of a few rows: LogoNav's decoder on the robot, one
// step's 7 tokens through 4 transformer layers of 1024 x 4096 weights. There the time is
// moving 200 MB of weights from memory: OpenBLAS's sgemm repacks the weight operand on every
// call (as much time as its kernel) and reaches about 6 GB/s, where one core reads 35 GB/s.
// This kernel reads W once, in its stored layout, 16 rows at a time while the next 16 rows are
// prefetched, and keeps the few x rows in cache; the 2 x 2 (weight rows x input rows) register
// block was the fastest of those measured on AMD EPYC (1 x 1 ... 4 x 7). About 2x OpenBLAS on
// those shapes with cold weights (bench: edge_bench). Sums are in a different order than
// OpenBLAS's: results agree to float rounding (relative 1e-6), not bit for bit.
#pragma once

#include <torch/torch.h>

#include <cstdint>

namespace erz::nav::internal {

// The most rows (the product of x's leading dimensions) the kernel is used for: beyond it the
// weights are reused enough that sgemm's packing pays for itself.
inline constexpr std::int64_t kFewRows = 16;

// y[m, n] = x[m, k] * w[n, k]' + bias[n]; bias may be null. All row-major and dense; y must not
// alias x or w. Uses AVX-512 or AVX2 where the CPU has it (checked once), plain C++ otherwise.
void FewRowsLinear(const float* x, std::int64_t m, std::int64_t k, const float* w, std::int64_t n,
                   const float* bias, float* y);

// The instruction sets the kernel is built for; FewRowsLinear uses the best the CPU has.
enum class FewRowsIsa { kPlain, kAvx2, kAvx512 };
bool FewRowsIsaSupported(FewRowsIsa isa);
// FewRowsLinear with a given instruction set (for tests); throws std::invalid_argument if the
// CPU lacks it.
void FewRowsLinearWith(FewRowsIsa isa, const float* x, std::int64_t m, std::int64_t k,
                       const float* w, std::int64_t n, const float* bias, float* y);

// Whether FewRowsLinear(x, weight, bias) applies: no autograd (inference mode or no grad
// mode), CPU float32 tensors, weight [n, k] dense, x [..., k] with at most kFewRows rows, bias
// undefined or [n] dense.
bool FewRowsLinearApplies(const torch::Tensor& x, const torch::Tensor& weight,
                          const torch::Tensor& bias);

// torch::linear(x, weight, bias) through the kernel; the caller checked FewRowsLinearApplies.
torch::Tensor FewRowsLinear(const torch::Tensor& x, const torch::Tensor& weight,
                            const torch::Tensor& bias);

// torch::linear(x, weight, bias) for more rows, through oneDNN's sgemm (the library libtorch
// already runs its convolutions on): with its AVX-512 kernels about 2x the OpenBLAS sgemm
// libtorch calls (OpenBLAS 0.3.21 takes this Zen 5 for a Haswell) on MBRA small's decoder
// shapes at batch 32 (256 x 128 by 128 x 128 ... 512: 200 against 85-110 GFLOP/s on one
// core). Applies where FewRowsLinear does, for any number of rows.
bool GemmLinearApplies(const torch::Tensor& x, const torch::Tensor& weight,
                       const torch::Tensor& bias);
torch::Tensor GemmLinear(const torch::Tensor& x, const torch::Tensor& weight,
                         const torch::Tensor& bias);

// torch::linear, through FewRowsLinear or GemmLinear where they apply.
torch::Tensor Linear(const torch::Tensor& x, const torch::Tensor& weight,
                     const torch::Tensor& bias);
inline torch::Tensor Linear(const torch::nn::Linear& layer, const torch::Tensor& x) {
  return Linear(x, layer->weight, layer->bias);
}

// Multi-head self-attention over short sequences, the part between the in and out
// projections: out[b, t, h*hd + c] = sum_s softmax_s(q_t . k_s / sqrt(hd)) v_s[c] for each batch
// b and head h, where q, k, v are the three d-wide thirds of qkv[b, t] (in_proj's output, the
// heads side by side in each). libtorch runs this as two bmm over batch x heads matrices of
// tokens x tokens, and its CPU bmm loops over them one small sgemm call (and three select ops)
// at a time: a third of MBRA small's decoder time at batch 32 for 8 tokens. Here one pass,
// written straight into the [B, T, d] layout the out projection reads (no transposes).
// qkv [B, T, 3d] and out [B, T, d] dense and not aliased; d divisible by heads.
void SelfAttention(const float* qkv, std::int64_t batch, std::int64_t tokens, std::int64_t d,
                   std::int64_t heads, float* out);
// The same on tensors: qkv [B, T, 3d] CPU float32 (made contiguous) -> [B, T, d].
torch::Tensor SelfAttention(const torch::Tensor& qkv, std::int64_t heads);

// A 2 x 2 average pool with stride 2 (avg_pool2d(x, 2)): the half-resolution context frames.
// libtorch 1.13's CPU kernel runs it at about 3 GB/s, half of MBRA small's context-token time at
// batch 32. Applies (AvgPool2x2Applies) without autograd to CPU float32 [N, C, H, W] with even H
// and W, dense in the contiguous or the channels-last layout; the result has x's layout. Sums
// each window in avg_pool2d's order: equal to it bit for bit. Throws std::invalid_argument where
// it does not apply.
bool AvgPool2x2Applies(const torch::Tensor& x);
torch::Tensor AvgPool2x2(const torch::Tensor& x);

}  // namespace erz::nav::internal
