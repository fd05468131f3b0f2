// The inference kernels (inference_kernels.h). The few-rows linear kernel: one body written
// with GCC vector types,
// instantiated for 16 lanes (AVX-512), 8 lanes (AVX2 + FMA) and plain C++, picked once by the
// CPU's features. Built with -ffp-contract=fast (CMakeLists.txt) so that a multiply and add
// are one FMA where the CPU has it.
#include "inference_kernels.h"

#include <ATen/record_function.h>
#include <oneapi/dnnl/dnnl.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

namespace erz::nav::internal {
namespace {

using Vec16 = float __attribute__((vector_size(64)));
using Vec8 = float __attribute__((vector_size(32)));

template <class V>
constexpr int kLanes = sizeof(V) / sizeof(float);

// (Vectors by reference, not by value: a vector argument or result would change the ABI of
// these helpers between the instantiations.)
template <class V>
[[gnu::always_inline]] inline void Load(V& v, const float* p) {
  std::memcpy(&v, p, sizeof v);
}

template <class V>
[[gnu::always_inline]] inline float Sum(const V& v) {
  float s = 0;
  for (int i = 0; i < kLanes<V>; ++i) s += v[i];
  return s;
}

// y[t * ldy + r] += dot(x row t, w row r) for R weight rows and T input rows, k split in
// vectors and a scalar tail; meanwhile `prefetch_lines` cache lines from `prefetch` are asked
// into L2, one per vector step.
template <class V, int R, int T>
[[gnu::always_inline]] inline void Block(const float* x, std::int64_t k, const float* w,
                                         float* y, std::int64_t ldy, const char* prefetch,
                                         std::int64_t prefetch_lines) {
  constexpr int L = kLanes<V>;
  V acc[R][T] = {};
  std::int64_t i = 0;
  for (; i + L <= k; i += L) {
    V wv[R];
    for (int r = 0; r < R; ++r) Load(wv[r], w + r * k + i);
    for (int t = 0; t < T; ++t) {
      V xv;
      Load(xv, x + t * k + i);
      for (int r = 0; r < R; ++r) acc[r][t] += wv[r] * xv;
    }
    if (prefetch_lines > 0) {
      __builtin_prefetch(prefetch, 0, 2);
      prefetch += 64;
      --prefetch_lines;
    }
  }
  for (; prefetch_lines > 0; --prefetch_lines, prefetch += 64) __builtin_prefetch(prefetch, 0, 2);
  for (int r = 0; r < R; ++r) {
    for (int t = 0; t < T; ++t) {
      float s = Sum(acc[r][t]);
      for (std::int64_t j = i; j < k; ++j) s += w[r * k + j] * x[t * k + j];
      y[t * ldy + r] += s;
    }
  }
}

// 16 weight rows (64 KB at k = 1024) at a time, each used for every input row while they are
// in cache; the next 16 rows are prefetched meanwhile, spread over the chunk's blocks.
template <class V>
[[gnu::always_inline]] inline void Kernel(const float* x, std::int64_t m, std::int64_t k,
                                          const float* w, std::int64_t n, const float* bias,
                                          float* y) {
  constexpr std::int64_t kChunk = 16;
  if (m == 0 || n == 0) return;  // nothing to write (and no blocks to spread prefetches over)
  for (std::int64_t t = 0; t < m; ++t) {
    for (std::int64_t o = 0; o < n; ++o) y[t * n + o] = bias ? bias[o] : 0.0f;
  }
  const std::int64_t line_floats = 64 / sizeof(float);
  for (std::int64_t c = 0; c < n; c += kChunk) {
    const std::int64_t rows = std::min(kChunk, n - c);
    const std::int64_t next_rows = std::clamp<std::int64_t>(n - c - rows, 0, kChunk);
    const char* prefetch = reinterpret_cast<const char*>(w + (c + rows) * k);
    std::int64_t lines = (next_rows * k + line_floats - 1) / line_floats;
    const std::int64_t blocks = ((m + 1) / 2) * ((rows + 1) / 2);
    const std::int64_t per_block = (lines + blocks - 1) / blocks;
    const auto take = [&] {
      const std::int64_t l = std::min(per_block, lines);
      lines -= l;
      return l;
    };
    for (std::int64_t t = 0; t < m; t += 2) {
      const float* xt = x + t * k;
      float* yt = y + t * n + c;
      for (std::int64_t r = 0; r < rows; r += 2) {
        const float* wr = w + (c + r) * k;
        const std::int64_t l = take();
        if (t + 1 < m && r + 1 < rows) {
          Block<V, 2, 2>(xt, k, wr, yt + r, n, prefetch, l);
        } else if (r + 1 < rows) {
          Block<V, 2, 1>(xt, k, wr, yt + r, n, prefetch, l);
        } else if (t + 1 < m) {
          Block<V, 1, 2>(xt, k, wr, yt + r, n, prefetch, l);
        } else {
          Block<V, 1, 1>(xt, k, wr, yt + r, n, prefetch, l);
        }
        prefetch += 64 * l;
      }
    }
  }
}

using KernelFn = void (*)(const float*, std::int64_t, std::int64_t, const float*, std::int64_t,
                          const float*, float*);

void KernelPlain(const float* x, std::int64_t m, std::int64_t k, const float* w, std::int64_t n,
                 const float* bias, float* y) {
  Kernel<Vec8>(x, m, k, w, n, bias, y);
}

// The x86-64 instantiations; elsewhere (an arm64 rover) the plain one, whose 8-lane vectors the
// compiler maps to the target's own (NEON: two 4-lane registers).
#if defined(__x86_64__)
__attribute__((target("avx512f"))) void Kernel512(const float* x, std::int64_t m,
                                                  std::int64_t k, const float* w, std::int64_t n,
                                                  const float* bias, float* y) {
  Kernel<Vec16>(x, m, k, w, n, bias, y);
}

__attribute__((target("avx2,fma"))) void Kernel256(const float* x, std::int64_t m,
                                                   std::int64_t k, const float* w, std::int64_t n,
                                                   const float* bias, float* y) {
  Kernel<Vec8>(x, m, k, w, n, bias, y);
}
#else
constexpr KernelFn Kernel512 = KernelPlain, Kernel256 = KernelPlain;  // never picked
#endif

KernelFn KernelFor(FewRowsIsa isa) {
  switch (isa) {
    case FewRowsIsa::kAvx512:
      return Kernel512;
    case FewRowsIsa::kAvx2:
      return Kernel256;
    case FewRowsIsa::kPlain:
      break;
  }
  return KernelPlain;
}

KernelFn PickKernel() {
  for (FewRowsIsa isa : {FewRowsIsa::kAvx512, FewRowsIsa::kAvx2}) {
    if (FewRowsIsaSupported(isa)) return KernelFor(isa);
  }
  return KernelPlain;
}

bool Dense(const torch::Tensor& t) {
  return t.device().is_cpu() && t.scalar_type() == torch::kFloat32 && t.is_contiguous() &&
         t.layout() == torch::kStrided;
}

}  // namespace

bool FewRowsIsaSupported(FewRowsIsa isa) {
  if (isa == FewRowsIsa::kPlain) return true;
#if defined(__x86_64__)
  __builtin_cpu_init();
  if (isa == FewRowsIsa::kAvx512) return __builtin_cpu_supports("avx512f");
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
  return false;
#endif
}

void FewRowsLinearWith(FewRowsIsa isa, const float* x, std::int64_t m, std::int64_t k,
                       const float* w, std::int64_t n, const float* bias, float* y) {
  if (!FewRowsIsaSupported(isa)) {
    throw std::invalid_argument("FewRowsLinearWith: this CPU lacks the instruction set " +
                                std::to_string(static_cast<int>(isa)));
  }
  KernelFor(isa)(x, m, k, w, n, bias, y);
}

void FewRowsLinear(const float* x, std::int64_t m, std::int64_t k, const float* w, std::int64_t n,
                   const float* bias, float* y) {
  static const KernelFn kernel = PickKernel();
  kernel(x, m, k, w, n, bias, y);
}

namespace {

// No autograd, CPU float32, weight [n, k] dense, x [..., k] with k > 0, bias undefined or [n]
// dense: what both of our linear kernels need.
bool OwnLinearApplies(const torch::Tensor& x, const torch::Tensor& weight,
                      const torch::Tensor& bias) {
  if (torch::GradMode::is_enabled() &&
      (x.requires_grad() || weight.requires_grad() || (bias.defined() && bias.requires_grad()))) {
    return false;
  }
  if (!x.defined() || !weight.defined() || x.dim() < 1 || weight.dim() != 2) return false;
  if (!x.device().is_cpu() || x.scalar_type() != torch::kFloat32 || !Dense(weight)) return false;
  if (weight.scalar_type() != torch::kFloat32) return false;
  const std::int64_t k = weight.size(1);
  if (x.size(-1) != k || k == 0) return false;
  return !bias.defined() || (Dense(bias) && bias.dim() == 1 && bias.size(0) == weight.size(0) &&
                             bias.scalar_type() == torch::kFloat32);
}

// A linear layer's operands: x made contiguous, as m rows of k, and y [..., n] to fill.
struct LinearCall {
  torch::Tensor x, y;
  std::int64_t m, k, n;
  LinearCall(const torch::Tensor& input, const torch::Tensor& weight)
      : x(input.contiguous()), k(weight.size(1)), n(weight.size(0)) {
    m = x.numel() / k;
    std::vector<std::int64_t> shape = input.sizes().vec();
    shape.back() = n;
    y = torch::empty(shape, input.options());
  }
};

}  // namespace

bool FewRowsLinearApplies(const torch::Tensor& x, const torch::Tensor& weight,
                          const torch::Tensor& bias) {
  return OwnLinearApplies(x, weight, bias) && x.numel() / weight.size(1) <= kFewRows;
}

bool GemmLinearApplies(const torch::Tensor& x, const torch::Tensor& weight,
                       const torch::Tensor& bias) {
  return OwnLinearApplies(x, weight, bias);
}

torch::Tensor GemmLinear(const torch::Tensor& x, const torch::Tensor& weight,
                         const torch::Tensor& bias) {
  RECORD_FUNCTION("erz::gemm_linear", std::vector<c10::IValue>{});  // seen by profilers
  LinearCall c(x, weight);
  const std::int64_t m = c.m, k = c.k, n = c.n;
  if (m == 0 || n == 0) return c.y;
  float* out = c.y.data_ptr<float>();
  float beta = 0;
  if (bias.defined()) {
    // sgemm adds to the bias rows (beta = 1): no second pass over y.
    const float* b = bias.data_ptr<float>();
    for (std::int64_t r = 0; r < m; ++r) std::memcpy(out + r * n, b, sizeof(float) * n);
    beta = 1;
  }
  // Row-major y[m, n] = x[m, k] * w[n, k]' (+ y); oneDNN's threads are the OpenMP ones libtorch
  // sets (at::set_num_threads).
  const dnnl_status_t status = dnnl_sgemm('N', 'T', m, n, k, 1.0f, c.x.data_ptr<float>(), k,
                                          weight.data_ptr<float>(), k, beta, out, n);
  if (status != dnnl_success) {
    throw std::runtime_error("GemmLinear: dnnl_sgemm failed with status " +
                             std::to_string(static_cast<int>(status)));
  }
  return c.y;
}

torch::Tensor FewRowsLinear(const torch::Tensor& x, const torch::Tensor& weight,
                            const torch::Tensor& bias) {
  RECORD_FUNCTION("erz::few_rows_linear", std::vector<c10::IValue>{});  // seen by profilers
  LinearCall c(x, weight);
  FewRowsLinear(c.x.data_ptr<float>(), c.m, c.k, weight.data_ptr<float>(), c.n,
                bias.defined() ? bias.data_ptr<float>() : nullptr, c.y.data_ptr<float>());
  return c.y;
}

torch::Tensor Linear(const torch::Tensor& x, const torch::Tensor& weight,
                     const torch::Tensor& bias) {
  if (!OwnLinearApplies(x, weight, bias)) return torch::linear(x, weight, bias);
  if (x.numel() / weight.size(1) <= kFewRows) return FewRowsLinear(x, weight, bias);
  return GemmLinear(x, weight, bias);
}

namespace {

// a . b with 8 partial sums, which the compiler keeps in vector registers (one running sum
// would be a chain of dependent adds, unvectorized without -ffast-math).
float Dot(const float* a, const float* b, std::int64_t n) {
  float acc[8] = {};
  std::int64_t i = 0;
  for (; i + 8 <= n; i += 8) {
    for (int l = 0; l < 8; ++l) acc[l] += a[i + l] * b[i + l];
  }
  float sum = 0;
  for (; i < n; ++i) sum += a[i] * b[i];
  for (float v : acc) sum += v;
  return sum;
}

}  // namespace

void SelfAttention(const float* qkv, std::int64_t batch, std::int64_t tokens, std::int64_t d,
                   std::int64_t heads, float* out) {
  const std::int64_t hd = d / heads, row = 3 * d;
  const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
  std::vector<float> p(static_cast<std::size_t>(tokens));
  for (std::int64_t b = 0; b < batch; ++b) {
    const float* base = qkv + b * tokens * row;
    for (std::int64_t h = 0; h < heads; ++h) {
      const float* k0 = base + d + h * hd;
      const float* v0 = base + 2 * d + h * hd;
      for (std::int64_t t = 0; t < tokens; ++t) {
        const float* q = base + t * row + h * hd;
        float top = -INFINITY;
        for (std::int64_t s = 0; s < tokens; ++s) {
          const float score = Dot(q, k0 + s * row, hd) * scale;
          p[static_cast<std::size_t>(s)] = score;
          top = std::max(top, score);
        }
        float sum = 0;
        for (float& e : p) sum += (e = std::exp(e - top));
        float* o = out + (b * tokens + t) * d + h * hd;
        std::fill(o, o + hd, 0.0f);
        for (std::int64_t s = 0; s < tokens; ++s) {
          const float* v = v0 + s * row;
          const float weight = p[static_cast<std::size_t>(s)] / sum;
          for (std::int64_t c = 0; c < hd; ++c) o[c] += weight * v[c];
        }
      }
    }
  }
}

torch::Tensor SelfAttention(const torch::Tensor& qkv, std::int64_t heads) {
  RECORD_FUNCTION("erz::self_attention", std::vector<c10::IValue>{});  // seen by profilers
  if (qkv.dim() != 3 || qkv.size(2) % 3 != 0 || (qkv.size(2) / 3) % heads != 0 ||
      !qkv.device().is_cpu() || qkv.scalar_type() != torch::kFloat32) {
    throw std::invalid_argument("SelfAttention: qkv must be CPU float32 [B, T, 3d] with d "
                                "divisible by the heads");
  }
  const torch::Tensor in = qkv.contiguous();
  const std::int64_t d = qkv.size(2) / 3;
  torch::Tensor out = torch::empty({qkv.size(0), qkv.size(1), d}, qkv.options());
  SelfAttention(in.data_ptr<float>(), qkv.size(0), qkv.size(1), d, heads, out.data_ptr<float>());
  return out;
}

bool AvgPool2x2Applies(const torch::Tensor& x) {
  if (torch::GradMode::is_enabled() && x.requires_grad()) return false;
  if (!x.defined() || x.dim() != 4 || !x.device().is_cpu() || x.scalar_type() != torch::kFloat32) {
    return false;
  }
  if (x.size(2) % 2 != 0 || x.size(3) % 2 != 0) return false;
  return x.is_contiguous() || x.is_contiguous(torch::MemoryFormat::ChannelsLast);
}

torch::Tensor AvgPool2x2(const torch::Tensor& x) {
  RECORD_FUNCTION("erz::avg_pool_2x2", std::vector<c10::IValue>{});  // seen by profilers
  if (!AvgPool2x2Applies(x)) {
    throw std::invalid_argument("AvgPool2x2: x must be CPU float32 [N, C, H, W] with even H and W, "
                                "contiguous or channels-last contiguous, without autograd");
  }
  const std::int64_t n = x.size(0), c = x.size(1), h = x.size(2), w = x.size(3);
  const std::int64_t oh = h / 2, ow = w / 2;
  // (a + b + c + d) / 4 in that order, as avg_pool2d sums its window (row by row).
  const auto mean4 = [](float p, float q, float r, float s) { return (((p + q) + r) + s) / 4.0f; };
  const float* in = x.data_ptr<float>();
  if (x.is_contiguous()) {
    torch::Tensor y = torch::empty({n, c, oh, ow}, x.options());
    float* out = y.data_ptr<float>();
    for (std::int64_t plane = 0; plane < n * c; ++plane) {
      const float* src = in + plane * h * w;
      float* dst = out + plane * oh * ow;
      for (std::int64_t r = 0; r < oh; ++r) {
        const float* top = src + 2 * r * w;
        const float* bottom = top + w;
        for (std::int64_t q = 0; q < ow; ++q) {
          dst[r * ow + q] = mean4(top[2 * q], top[2 * q + 1], bottom[2 * q], bottom[2 * q + 1]);
        }
      }
    }
    return y;
  }
  // Channels last: a pixel's c channels side by side, rows of w * c floats.
  torch::Tensor y = torch::empty({n, c, oh, ow}, x.options().memory_format(torch::MemoryFormat::ChannelsLast));
  float* out = y.data_ptr<float>();
  const std::int64_t row = w * c;
  for (std::int64_t image = 0; image < n; ++image) {
    const float* src = in + image * h * row;
    float* dst = out + image * oh * ow * c;
    for (std::int64_t r = 0; r < oh; ++r) {
      const float* top = src + 2 * r * row;
      const float* bottom = top + row;
      float* o = dst + r * ow * c;
      for (std::int64_t q = 0; q < ow; ++q) {
        const float* t0 = top + 2 * q * c;
        const float* b0 = bottom + 2 * q * c;
        for (std::int64_t ch = 0; ch < c; ++ch) {
          o[q * c + ch] = mean4(t0[ch], t0[c + ch], b0[ch], b0[c + ch]);
        }
      }
    }
  }
  return y;
}

}  // namespace erz::nav::internal
