// MBRA and LogoNav networks (nav/networks.h). Module and member names follow the authors'
// release (ExAug_dist_delay / IL_gps on efficientnet_pytorch and ViNT's MultiLayerDecoder) so
// that state_dict names, shapes and order are theirs.
#include "nav/networks.h"

#include "inference_kernels.h"

#include <cmath>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <utility>
#include <vector>

namespace erz::nav {
namespace {

namespace F = torch::nn::functional;
using torch::Tensor;

std::string ShapeString(const Tensor& t) {
  if (!t.defined()) return "undefined";
  std::ostringstream out;
  out << t.sizes();
  return out.str();
}

// Checks `t` is a floating tensor of `shape` (-1: any, later required to equal `batch`).
void CheckInput(const Tensor& t, const char* what, const char* expected,
                std::initializer_list<int64_t> shape, const char* net) {
  bool ok = t.defined() && t.is_floating_point() && t.dim() == static_cast<int64_t>(shape.size());
  if (ok) {
    int64_t i = 0;
    for (int64_t s : shape) {
      if (s >= 0 ? t.size(i) != s : t.size(i) < 1) ok = false;
      ++i;
    }
  }
  if (!ok) {
    throw std::invalid_argument(std::string(net) + "::forward: " + what + " must be a float " +
                                expected + " tensor, got " + ShapeString(t) +
                                (t.defined() && !t.is_floating_point() ? " (not floating)" : ""));
  }
}

void CheckBatch(const Tensor& t, const char* what, int64_t batch, const char* net) {
  if (t.size(0) != batch) {
    throw std::invalid_argument(std::string(net) + "::forward: " + what + " has batch size " +
                                std::to_string(t.size(0)) + ", obs has " + std::to_string(batch));
  }
}

// One fused kernel (x * sigmoid(x) as two ops and a temporary cost PyTorch eager's F.silu 20 %).
Tensor Swish(const Tensor& x) { return torch::silu(x); }

// Whether a forward pass may take the inference-only shortcuts below (folded batch norm, the
// fused encoder layer): the module is in eval mode and no gradient is being recorded for
// `params` (the condition of PyTorch's own TransformerEncoderLayer fast path).
bool InferenceOnly(const torch::nn::Module& module, std::initializer_list<const Tensor*> params) {
  if (module.is_training()) return false;
  if (!torch::GradMode::is_enabled()) return true;
  for (const Tensor* p : params) {
    if (p->requires_grad()) return false;
  }
  return true;
}

// TF "same" padding of one conv: total = max((ceil(n / s) - 1) * s + k - n, 0), split with the
// smaller half first (efficientnet_pytorch's Conv2dStaticSamePadding).
std::pair<int, int> SamePad(int size, int kernel, int stride) {
  const int out = (size + stride - 1) / stride;
  const int total = std::max((out - 1) * stride + kernel - size, 0);
  return {total / 2, total - total / 2};
}

// EfficientNet-B0 stages: (repeats, kernel, stride, expand, in, out).
struct StageArgs {
  int repeats, kernel, stride, expand, in, out;
};
constexpr StageArgs kB0Stages[] = {
    {1, 3, 1, 1, 32, 16},  {2, 3, 2, 6, 16, 24},   {2, 5, 2, 6, 24, 40},  {3, 3, 2, 6, 40, 80},
    {3, 5, 1, 6, 80, 112}, {4, 5, 2, 6, 112, 192}, {1, 3, 1, 6, 192, 320}};
constexpr int kB0Blocks = 16;
constexpr int kB0StemChannels = 32;
constexpr int kB0HeadChannels = 1280;
constexpr double kB0BnEps = 1e-3;
constexpr double kB0BnMomentum = 0.01;  // torch terms (TF's 0.99)
constexpr double kB0DropConnect = 0.2;
constexpr double kB0Dropout = 0.2;
constexpr double kB0SeRatio = 0.25;
constexpr int kB0StaticImageSize = 224;  // the release's default global image_size

torch::nn::BatchNorm2d B0BatchNorm(int channels) {
  return torch::nn::BatchNorm2d(
      torch::nn::BatchNorm2dOptions(channels).eps(kB0BnEps).momentum(kB0BnMomentum));
}

torch::nn::Conv2d Conv(int in, int out, int kernel, int stride, bool bias, int groups = 1,
                       int padding = 0) {
  return torch::nn::Conv2d(torch::nn::Conv2dOptions(in, out, kernel)
                               .stride(stride)
                               .padding(padding)
                               .groups(groups)
                               .bias(bias));
}

// A convolution and the batch norm after it. In inference (InferenceOnly) the batch norm is an
// affine map per channel, (conv(x) - mean) * a + beta with a = gamma / sqrt(var + eps), folded
// into the convolution: conv(x; w * a, beta + (b - mean) * a), one kernel and no pass over the
// activations (batch norm was 15 % of PyTorch eager's EfficientNet time). The folded weights are
// kept, and recomputed when a source tensor was replaced or written in place (its version
// counter: loading a state dict, an optimizer step). Outputs equal the unfused ones up to float
// rounding. Not a module: `conv` and `bn` stay registered under their names in the owner.
class ConvBn {
 public:
  ConvBn() = default;
  ConvBn(torch::nn::Conv2d conv, torch::nn::BatchNorm2d bn)
      : conv_(std::move(conv)), bn_(std::move(bn)) {}

  Tensor operator()(const Tensor& x) {
    if (!InferenceOnly(*bn_, {&conv_->weight, &bn_->weight, &bn_->bias})) return bn_(conv_(x));
    const std::vector<Tensor> sources = Sources();
    // Inference tensors (parameters made under c10::InferenceMode) keep no version counter,
    // so a cached fold of them could go stale unseen.
    for (const Tensor& t : sources) {
      if (t.is_inference()) return bn_(conv_(x));
    }
    const auto format = x.suggest_memory_format();
    if (!FoldIsCurrent(sources, format)) Fold(sources, format);
    const auto& o = conv_->options;
    return torch::conv2d(x, weight_, bias_, o.stride(),
                         c10::get<torch::ExpandingArray<2>>(o.padding()), o.dilation(), o.groups());
  }

 private:
  std::vector<Tensor> Sources() const {
    std::vector<Tensor> s = {conv_->weight, bn_->weight, bn_->bias, bn_->running_mean,
                             bn_->running_var};
    if (conv_->bias.defined()) s.push_back(conv_->bias);
    return s;
  }
  bool FoldIsCurrent(const std::vector<Tensor>& sources, torch::MemoryFormat format) const {
    if (sources.size() != sources_.size() || format != format_) return false;
    for (size_t i = 0; i < sources.size(); ++i) {
      if (!sources[i].is_same(sources_[i]) || sources[i]._version() != versions_[i]) return false;
    }
    return true;
  }
  // The folded weight in the layout of the activations (channels-last ones, EfficientNet's in
  // inference, want channels-last weights: no reorder per call).
  void Fold(const std::vector<Tensor>& sources, torch::MemoryFormat format) {
    torch::NoGradGuard no_grad;
    const Tensor a = bn_->weight / torch::sqrt(bn_->running_var + bn_->options.eps());
    weight_ = (conv_->weight * a.reshape({-1, 1, 1, 1})).contiguous(format);
    const Tensor b = conv_->bias.defined() ? conv_->bias - bn_->running_mean : -bn_->running_mean;
    bias_ = bn_->bias + b * a;
    sources_ = sources;
    format_ = format;
    versions_.clear();
    for (const Tensor& t : sources) versions_.push_back(t._version());
  }

  torch::nn::Conv2d conv_{nullptr};
  torch::nn::BatchNorm2d bn_{nullptr};
  std::vector<Tensor> sources_;  // held: the same tensors, not just equal addresses
  std::vector<int64_t> versions_;
  torch::MemoryFormat format_ = torch::MemoryFormat::Contiguous;
  Tensor weight_, bias_;
};

// An image encoder: [N, C, 96, 96] -> pooled features [N, F] (after the encoder's own dropout).
class ImageEncoderImpl : public torch::nn::Module {
 public:
  virtual Tensor Features(const Tensor& images) = 0;
};

// efficientnet_pytorch's MBConvBlock.
class MBConvBlockImpl : public torch::nn::Module {
 public:
  MBConvBlockImpl(int in, int out, int kernel, int stride, int expand, std::array<int, 4> pad,
                  double drop_connect)
      : in_(in), out_(out), stride_(stride), drop_connect_(drop_connect) {
    const int mid = in * expand;
    if (expand != 1) {
      expand_conv_ = register_module("_expand_conv", Conv(in, mid, 1, 1, false));
      bn0_ = register_module("_bn0", B0BatchNorm(mid));
    }
    // A symmetric "same" padding is the convolution's own (no padded copy of the activations);
    // an asymmetric one (the stride-2 blocks) is a zero pad first.
    const bool symmetric = pad[0] == pad[1] && pad[2] == pad[3] && pad[0] == pad[2];
    if (!symmetric) explicit_pad_ = pad;
    depthwise_conv_ = register_module(
        "_depthwise_conv", Conv(mid, mid, kernel, stride, false, mid, symmetric ? pad[0] : 0));
    bn1_ = register_module("_bn1", B0BatchNorm(mid));
    // The squeeze width is relative to the block's input filters, not the expanded ones.
    const int squeezed = std::max(1, static_cast<int>(in * kB0SeRatio));
    se_reduce_ = register_module("_se_reduce", Conv(mid, squeezed, 1, 1, true));
    se_expand_ = register_module("_se_expand", Conv(squeezed, mid, 1, 1, true));
    project_conv_ = register_module("_project_conv", Conv(mid, out, 1, 1, false));
    bn2_ = register_module("_bn2", B0BatchNorm(out));
    if (expand_conv_) expand_ = ConvBn(expand_conv_, bn0_);
    depthwise_ = ConvBn(depthwise_conv_, bn1_);
    project_ = ConvBn(project_conv_, bn2_);
  }

  Tensor forward(const Tensor& inputs) {
    Tensor x = inputs;
    if (expand_conv_) x = Swish(expand_(x));
    if (explicit_pad_) {
      const auto& p = *explicit_pad_;
      x = F::pad(x, F::PadFuncOptions({p[0], p[1], p[2], p[3]}));
    }
    x = Swish(depthwise_(x));
    Tensor squeezed = se_expand_(Swish(se_reduce_(x.mean({2, 3}, /*keepdim=*/true))));
    x = torch::sigmoid(squeezed) * x;
    x = project_(x);
    if (stride_ == 1 && in_ == out_) {
      if (is_training() && drop_connect_ > 0) {
        // Per-sample stochastic depth: keep with probability 1 - p, rescaled.
        const double keep = 1.0 - drop_connect_;
        Tensor mask = torch::floor(keep + torch::rand({x.size(0), 1, 1, 1}, x.options()));
        x = x / keep * mask;
      }
      x = x + inputs;
    }
    return x;
  }

 private:
  int in_, out_, stride_;
  std::optional<std::array<int, 4>> explicit_pad_;  // (left, right, top, bottom)
  double drop_connect_;
  torch::nn::Conv2d expand_conv_{nullptr}, depthwise_conv_{nullptr}, se_reduce_{nullptr},
      se_expand_{nullptr}, project_conv_{nullptr};
  torch::nn::BatchNorm2d bn0_{nullptr}, bn1_{nullptr}, bn2_{nullptr};
  ConvBn expand_, depthwise_, project_;
};
TORCH_MODULE(MBConvBlock);

// efficientnet_pytorch's EfficientNet (b0), include_top: avg pool, flatten, dropout 0.2. The
// 1000-class _fc is kept for the names but never called, as in the release.
class EfficientNetB0Impl : public ImageEncoderImpl {
 public:
  explicit EfficientNetB0Impl(int in_channels) {
    const auto pads = internal::EfficientNetB0Paddings(kB0StaticImageSize);
    stem_pad_ = pads[0];
    conv_stem_ = register_module("_conv_stem", Conv(in_channels, kB0StemChannels, 3, 2, false));
    bn0_ = register_module("_bn0", B0BatchNorm(kB0StemChannels));
    blocks_ = register_module("_blocks", torch::nn::ModuleList());
    int index = 0;
    for (const StageArgs& stage : kB0Stages) {
      for (int r = 0; r < stage.repeats; ++r, ++index) {
        blocks_->push_back(MBConvBlock(r == 0 ? stage.in : stage.out, stage.out, stage.kernel,
                                       r == 0 ? stage.stride : 1, stage.expand, pads[index + 1],
                                       kB0DropConnect * index / kB0Blocks));
        block_refs_.push_back(blocks_->ptr<MBConvBlockImpl>(index));
      }
    }
    conv_head_ = register_module("_conv_head", Conv(320, kB0HeadChannels, 1, 1, false));
    bn1_ = register_module("_bn1", B0BatchNorm(kB0HeadChannels));
    fc_ = register_module("_fc", torch::nn::Linear(kB0HeadChannels, 1000));
    stem_ = ConvBn(conv_stem_, bn0_);
    head_ = ConvBn(conv_head_, bn1_);
  }

  Tensor Features(const Tensor& images) override {
    Tensor x =
        F::pad(images, F::PadFuncOptions({stem_pad_[0], stem_pad_[1], stem_pad_[2], stem_pad_[3]}));
    // In inference the activations are channels-last (NHWC), oneDNN's native layout: its
    // convolutions then skip the reorder of every input and output (24 frames on one core: 61
    // -> 50 ms); every later op keeps the layout, and ConvBn folds the weights channels-last.
    if (InferenceOnly(*this, {&conv_stem_->weight})) {
      x = x.contiguous(torch::MemoryFormat::ChannelsLast);
    }
    x = Swish(stem_(x));
    for (const auto& block : block_refs_) x = block->forward(x);
    x = Swish(head_(x));
    x = x.mean({2, 3});
    return F::dropout(x, F::DropoutFuncOptions().p(kB0Dropout).training(is_training()));
  }

 private:
  std::array<int, 4> stem_pad_{};
  torch::nn::Conv2d conv_stem_{nullptr}, conv_head_{nullptr};
  torch::nn::BatchNorm2d bn0_{nullptr}, bn1_{nullptr};
  torch::nn::ModuleList blocks_{nullptr};
  std::vector<std::shared_ptr<MBConvBlockImpl>> block_refs_;
  torch::nn::Linear fc_{nullptr};
  ConvBn stem_, head_;
};

// The small size's encoder: 4 strided conv + BN + ReLU layers, then a global average pool or
// (spatial) a 1x1 reduction and a 3x3 grid of averages, flattened.
class SmallCnnImpl : public ImageEncoderImpl {
 public:
  SmallCnnImpl(int in_channels, int features, bool spatial) {
    const int widths[] = {16, 32, 64, features};
    const int kernels[] = {5, 3, 3, 3};
    int in = in_channels;
    for (int i = 0; i < 4; ++i) {
      convs_.push_back(
          register_module("conv" + std::to_string(i),
                          Conv(in, widths[i], kernels[i], 2, false, 1, kernels[i] / 2)));
      bns_.push_back(register_module("bn" + std::to_string(i), torch::nn::BatchNorm2d(widths[i])));
      layers_.emplace_back(convs_.back(), bns_.back());
      in = widths[i];
    }
    if (spatial) {
      reduce_ = register_module("reduce", Conv(features, kSpatialChannels, 1, 1, false));
      bn_reduce_ = register_module("bn_reduce", torch::nn::BatchNorm2d(kSpatialChannels));
      reduce_layer_ = ConvBn(reduce_, bn_reduce_);
    }
  }

  Tensor Features(const Tensor& images) override {
    Tensor x = images;
    // ReLU in place (6 % of relabeling's time less): each layer's output is a fresh tensor, and
    // batch norm's backward needs its input, not its output.
    for (ConvBn& layer : layers_) x = layer(x).relu_();
    if (!reduce_) return x.mean({2, 3});
    x = reduce_layer_(x).relu_();
    return F::adaptive_avg_pool2d(x, F::AdaptiveAvgPool2dFuncOptions({3, 3})).flatten(1);
  }

 private:
  std::vector<torch::nn::Conv2d> convs_;
  std::vector<torch::nn::BatchNorm2d> bns_;
  torch::nn::Conv2d reduce_{nullptr};
  torch::nn::BatchNorm2d bn_reduce_{nullptr};
  std::vector<ConvBn> layers_;
  ConvBn reduce_layer_;
};

std::shared_ptr<ImageEncoderImpl> MakeEncoder(const NetConfig& config, int in_channels) {
  if (config.size == NetSize::kPaper) return std::make_shared<EfficientNetB0Impl>(in_channels);
  return std::make_shared<SmallCnnImpl>(in_channels, config.encoder_features, config.spatial);
}

// torch's MultiheadAttention (self-attention, batch first) with its parameter names.
class SelfAttentionImpl : public torch::nn::Module {
 public:
  SelfAttentionImpl(int d_model, int heads, double dropout) : heads_(heads), dropout_(dropout) {
    in_proj_weight_ = register_parameter("in_proj_weight", torch::empty({3 * d_model, d_model}));
    in_proj_bias_ = register_parameter("in_proj_bias", torch::zeros({3 * d_model}));
    out_proj_ = register_module("out_proj", torch::nn::Linear(d_model, d_model));
    torch::NoGradGuard no_grad;
    torch::nn::init::xavier_uniform_(in_proj_weight_);
    out_proj_->bias.zero_();
  }

  // x [B, T, d] -> [B, T, d]
  Tensor forward(const Tensor& x) {
    if (OwnKernels(x)) {
      const Tensor qkv = internal::Linear(x, in_proj_weight_, in_proj_bias_);
      return internal::Linear(out_proj_, internal::SelfAttention(qkv, heads_));
    }
    const int64_t b = x.size(0), t = x.size(1), d = x.size(2), hd = d / heads_;
    auto qkv = internal::Linear(x, in_proj_weight_, in_proj_bias_).chunk(3, -1);
    auto heads = [&](const Tensor& y) { return y.reshape({b, t, heads_, hd}).transpose(1, 2); };
    Tensor q = heads(qkv[0]) * (1.0 / std::sqrt(static_cast<double>(hd)));
    Tensor attn = torch::softmax(torch::matmul(q, heads(qkv[1]).transpose(-2, -1)), -1);
    attn = F::dropout(attn, F::DropoutFuncOptions().p(dropout_).training(is_training()));
    Tensor out = torch::matmul(attn, heads(qkv[2])).transpose(1, 2).reshape({b, t, d});
    return internal::Linear(out_proj_, out);
  }

  // Inference on the CPU: the projections and the attention on inference_kernels.h's kernels.
  bool OwnKernels(const Tensor& x) const {
    return x.dim() == 3 && x.device().is_cpu() && x.scalar_type() == torch::kFloat32 &&
           InferenceOnly(*this, {&in_proj_weight_, &in_proj_bias_, &out_proj_->weight});
  }
  int64_t heads() const { return heads_; }
  const Tensor& in_proj_weight() const { return in_proj_weight_; }
  const Tensor& in_proj_bias() const { return in_proj_bias_; }
  const torch::nn::Linear& out_proj() const { return out_proj_; }

 private:
  int64_t heads_;
  double dropout_;
  Tensor in_proj_weight_, in_proj_bias_;
  torch::nn::Linear out_proj_{nullptr};
};
TORCH_MODULE(SelfAttention);

// torch's TransformerEncoderLayer(norm_first=True, activation=gelu, batch_first=True). In
// inference on the CPU it runs op by op on inference_kernels.h's kernels (the attention in one
// pass, the linear layers of a batch of one at memory speed): 1.5-2x faster than PyTorch's own
// fast path for our shapes, the fused kernel of the whole layer that nn.TransformerEncoderLayer
// calls in eval mode without gradients, which spends a third of MBRA small's decoder in bmm's
// per-matrix overhead and whose sgemm repacks the paper decoder's weights on every call. That
// fused kernel is still the path for inference on a GPU. Otherwise (training) the layer runs op
// by op with torch's ops, dropout included.
class EncoderLayerImpl : public torch::nn::Module {
 public:
  explicit EncoderLayerImpl(const NetConfig& c) : d_model_(c.d_model), dropout_(c.dropout) {
    self_attn_ = register_module("self_attn", SelfAttention(c.d_model, c.heads, c.dropout));
    linear1_ = register_module("linear1", torch::nn::Linear(c.d_model, c.feed_forward));
    linear2_ = register_module("linear2", torch::nn::Linear(c.feed_forward, c.d_model));
    auto norm = [&] {
      return torch::nn::LayerNorm(torch::nn::LayerNormOptions({c.d_model}).eps(kLayerNormEps));
    };
    norm1_ = register_module("norm1", norm());
    norm2_ = register_module("norm2", norm());
  }

  Tensor forward(Tensor x) {
    if (UseFusedKernel(x) && !x.device().is_cpu()) {
      const SelfAttentionImpl& a = *self_attn_;
      return at::_transformer_encoder_layer_fwd(
          x, d_model_, a.heads(), a.in_proj_weight(), a.in_proj_bias(), a.out_proj()->weight,
          a.out_proj()->bias, /*use_gelu=*/true, /*norm_first=*/true, kLayerNormEps, norm1_->weight,
          norm1_->bias, norm2_->weight, norm2_->bias, linear1_->weight, linear1_->bias,
          linear2_->weight, linear2_->bias);
    }
    x = x + Drop(self_attn_(norm1_(x)));
    return x + Drop(internal::Linear(
                   linear2_, Drop(torch::gelu(internal::Linear(linear1_, norm2_(x))))));
  }

 private:
  static constexpr double kLayerNormEps = 1e-5;
  // PyTorch's conditions for its fast path that can fail here: inference, a batched input and
  // an even number of heads (the fused kernel's requirement).
  bool UseFusedKernel(const Tensor& x) const {
    const SelfAttentionImpl& a = *self_attn_;
    return x.dim() == 3 && a.heads() % 2 == 0 &&
           InferenceOnly(*this,
                         {&a.in_proj_weight(), &a.in_proj_bias(), &a.out_proj()->weight,
                          &linear1_->weight, &linear2_->weight, &norm1_->weight, &norm2_->weight});
  }
  Tensor Drop(const Tensor& x) {
    return F::dropout(x, F::DropoutFuncOptions().p(dropout_).training(is_training()));
  }
  int64_t d_model_;
  double dropout_;
  SelfAttention self_attn_{nullptr};
  torch::nn::Linear linear1_{nullptr}, linear2_{nullptr};
  torch::nn::LayerNorm norm1_{nullptr}, norm2_{nullptr};
};
TORCH_MODULE(EncoderLayer);

class PositionalEncodingImpl : public torch::nn::Module {
 public:
  PositionalEncodingImpl(int d_model, int tokens) {
    Tensor pe = torch::zeros({tokens, d_model});
    Tensor pos = torch::arange(0, tokens, torch::kFloat).unsqueeze(1);
    Tensor div = torch::exp(torch::arange(0, d_model, 2, torch::kFloat) *
                            static_cast<float>(-std::log(10000.0) / d_model));
    using torch::indexing::None;
    using torch::indexing::Slice;
    pe.index_put_({Slice(), Slice(0, None, 2)}, torch::sin(pos * div));
    pe.index_put_({Slice(), Slice(1, None, 2)}, torch::cos(pos * div));
    pos_enc_ = register_buffer("pos_enc", pe.unsqueeze(0));
  }
  Tensor forward(const Tensor& x) { return x + pos_enc_.slice(1, 0, x.size(1)); }

 private:
  Tensor pos_enc_;
};
TORCH_MODULE(PositionalEncoding);

class TransformerStackImpl : public torch::nn::Module {
 public:
  TransformerStackImpl(const NetConfig& c, const EncoderLayer& prototype) {
    layers_ = register_module("layers", torch::nn::ModuleList());
    const auto source = prototype->named_parameters();
    torch::NoGradGuard no_grad;
    for (int i = 0; i < c.layers; ++i) {
      EncoderLayer layer(c);
      // nn.TransformerEncoder deep-copies its template: every layer starts equal to it.
      for (auto& p : layer->named_parameters()) p.value().copy_(source[p.key()]);
      layers_->push_back(layer);
      refs_.push_back(layer.ptr());
    }
  }
  Tensor forward(Tensor x) {
    for (const auto& layer : refs_) x = layer->forward(x);
    return x;
  }

 private:
  torch::nn::ModuleList layers_{nullptr};
  std::vector<std::shared_ptr<EncoderLayerImpl>> refs_;
};
TORCH_MODULE(TransformerStack);

// ViNT's MultiLayerDecoder: positions, encoder layers, flatten, output MLP with ReLU after each.
class DecoderImpl : public torch::nn::Module {
 public:
  DecoderImpl(const NetConfig& c, int tokens) {
    positional_encoding_ =
        register_module("positional_encoding", PositionalEncoding(c.d_model, tokens));
    sa_layer_ = register_module("sa_layer", EncoderLayer(c));
    sa_decoder_ = register_module("sa_decoder", TransformerStack(c, sa_layer_));
    output_layers_ = register_module("output_layers", torch::nn::ModuleList());
    const std::vector<int> widths = c.size == NetSize::kPaper
                                        ? std::vector<int>{c.d_model, 256, 128, 64, 32}
                                        : std::vector<int>{256, 128, 64, 32, 32};
    int in = tokens * c.d_model;
    for (int w : widths) {
      torch::nn::Linear layer(in, w);
      output_layers_->push_back(layer);
      refs_.push_back(layer);
      in = w;
    }
  }
  // [B, T, d] -> [B, 32]
  Tensor forward(Tensor x) {
    x = sa_decoder_(positional_encoding_(x)).flatten(1);
    for (auto& layer : refs_) x = torch::relu(internal::Linear(layer, x));
    return x;
  }

 private:
  PositionalEncoding positional_encoding_{nullptr};
  EncoderLayer sa_layer_{nullptr};
  TransformerStack sa_decoder_{nullptr};
  torch::nn::ModuleList output_layers_{nullptr};
  std::vector<torch::nn::Linear> refs_;
};
TORCH_MODULE(Decoder);

torch::nn::Sequential Head(int in, int out) {
  return torch::nn::Sequential(torch::nn::Linear(in, out));
}

// The half-resolution context frames: avg_pool2d(frames, 2), in inference on the CPU on
// inference_kernels.h's kernel (equal bit for bit).
Tensor HalfResolution(const Tensor& frames) {
  if (internal::AvgPool2x2Applies(frames)) return internal::AvgPool2x2(frames);
  return F::avg_pool2d(frames, F::AvgPool2dFuncOptions(2));
}

// obs [B, 18, H, W] -> tokens [B, 6, d]: the frames are encoded as one batch, frame-major.
// With half_res_context the 5 older frames are one batch at half resolution and the newest
// another at full resolution.
Tensor EncodeFrames(ImageEncoderImpl& encoder, torch::nn::Linear& compress, const Tensor& obs,
                    bool half_res_context) {
  const int64_t b = obs.size(0);
  if (!half_res_context) {
    Tensor frames = obs.reshape({b, kContextFrames, 3, obs.size(2), obs.size(3)})
                        .transpose(0, 1)
                        .reshape({kContextFrames * b, 3, obs.size(2), obs.size(3)});
    Tensor tokens = internal::Linear(compress, encoder.Features(frames));
    return tokens.reshape({kContextFrames, b, tokens.size(1)}).transpose(0, 1);
  }
  constexpr int64_t kOlder = kContextFrames - 1;
  Tensor older = obs.slice(1, 0, 3 * kOlder)
                     .reshape({b, kOlder, 3, obs.size(2), obs.size(3)})
                     .transpose(0, 1)
                     .reshape({kOlder * b, 3, obs.size(2), obs.size(3)});
  older = HalfResolution(older);
  Tensor older_tokens = internal::Linear(compress, encoder.Features(older));
  older_tokens = older_tokens.reshape({kOlder, b, older_tokens.size(1)}).transpose(0, 1);
  Tensor newest =
      internal::Linear(compress, encoder.Features(obs.slice(1, 3 * kOlder, 3 * kContextFrames)));
  return torch::cat({older_tokens, newest.unsqueeze(1)}, 1);
}

const NetConfig& Validated(const NetConfig& config) {
  config.Validate();
  return config;
}

}  // namespace

std::string_view NetSizeName(NetSize size) { return size == NetSize::kPaper ? "paper" : "small"; }

NetSize ParseNetSize(std::string_view name) {
  if (name == "small") return NetSize::kSmall;
  if (name == "paper") return NetSize::kPaper;
  throw std::invalid_argument("unknown network size '" + std::string(name) +
                              "' (expected small or paper)");
}

NetConfig NetConfig::For(NetSize size) {
  NetConfig c;
  c.size = size;
  if (size == NetSize::kSmall) {
    c.spatial = true;
    c.half_res_context = true;
    c.packed_scalars = true;
  }
  if (size == NetSize::kPaper) {
    c.d_model = 1024;
    c.heads = 4;
    c.layers = 4;
    c.feed_forward = 4096;
    c.dropout = 0.1;
    c.encoder_features = kB0HeadChannels;
  }
  return c;
}

void NetConfig::Validate() const {
  auto positive = [](int v, const char* name) {
    if (v <= 0) {
      throw std::invalid_argument(std::string("NetConfig.") + name + " must be positive, got " +
                                  std::to_string(v));
    }
  };
  positive(d_model, "d_model");
  positive(heads, "heads");
  positive(layers, "layers");
  positive(feed_forward, "feed_forward");
  positive(encoder_features, "encoder_features");
  if (d_model % heads != 0) {
    throw std::invalid_argument("NetConfig.d_model (" + std::to_string(d_model) +
                                ") must be divisible by heads (" + std::to_string(heads) + ")");
  }
  if (!(dropout >= 0 && dropout < 1)) {
    throw std::invalid_argument("NetConfig.dropout must be in [0, 1), got " +
                                std::to_string(dropout));
  }
  if (!(max_linear_mps > 0 && max_linear_mps <= 5 && max_angular_rps > 0 &&
        max_angular_rps <= 10)) {
    throw std::invalid_argument("NetConfig.max_linear_mps / max_angular_rps must be in (0, 5] / "
                                "(0, 10], got " + std::to_string(max_linear_mps) + " / " +
                                std::to_string(max_angular_rps));
  }
  if (size == NetSize::kPaper && (spatial || half_res_context || packed_scalars)) {
    throw std::invalid_argument(
        "NetConfig.spatial, half_res_context and packed_scalars are small-only");
  }
  if (size == NetSize::kPaper && encoder_features != kB0HeadChannels) {
    throw std::invalid_argument("NetConfig.encoder_features must be 1280 for paper, got " +
                                std::to_string(encoder_features));
  }
}

nlohmann::json NetConfig::ToJson() const {
  return {{"size", std::string(NetSizeName(size))},
          {"d_model", d_model},
          {"heads", heads},
          {"layers", layers},
          {"feed_forward", feed_forward},
          {"dropout", dropout},
          {"encoder_features", encoder_features},
          {"max_linear_mps", max_linear_mps},
          {"max_angular_rps", max_angular_rps},
          {"spatial", spatial},
          {"half_res_context", half_res_context},
          {"packed_scalars", packed_scalars}};
}

int NetConfig::EncoderOutputFeatures() const {
  return spatial ? kSpatialChannels * 9 : encoder_features;
}

NetConfig NetConfig::FromJson(const nlohmann::json& j) {
  if (!j.is_object()) throw std::invalid_argument("NetConfig: expected a JSON object");
  NetSize size = NetSize::kSmall;
  if (j.contains("size")) {
    if (!j["size"].is_string()) throw std::invalid_argument("NetConfig.size must be a string");
    size = ParseNetSize(j["size"].get<std::string>());
  }
  NetConfig c = For(size);
  auto get_int = [&](const char* name, int& field) {
    if (!j.contains(name)) return;
    const auto& v = j[name];
    if (!v.is_number_integer() || v.get<int64_t>() != static_cast<int>(v.get<int64_t>())) {
      throw std::invalid_argument(std::string("NetConfig.") + name + " must be an integer");
    }
    field = v.get<int>();
  };
  get_int("d_model", c.d_model);
  get_int("heads", c.heads);
  get_int("layers", c.layers);
  get_int("feed_forward", c.feed_forward);
  get_int("encoder_features", c.encoder_features);
  if (j.contains("dropout")) {
    if (!j["dropout"].is_number()) {
      throw std::invalid_argument("NetConfig.dropout must be a number");
    }
    c.dropout = j["dropout"].get<double>();
  }
  auto get_double = [&](const char* name, double& field) {
    if (!j.contains(name)) return;
    if (!j[name].is_number()) {
      throw std::invalid_argument(std::string("NetConfig.") + name + " must be a number");
    }
    field = j[name].get<double>();
  };
  get_double("max_linear_mps", c.max_linear_mps);
  get_double("max_angular_rps", c.max_angular_rps);
  // A stored config without these keys predates them: what those models were.
  auto get_bool = [&](const char* name, bool& field) {
    if (!j.contains(name)) {
      field = false;
      return;
    }
    if (!j[name].is_boolean()) {
      throw std::invalid_argument(std::string("NetConfig.") + name + " must be a boolean");
    }
    field = j[name].get<bool>();
  };
  get_bool("spatial", c.spatial);
  get_bool("half_res_context", c.half_res_context);
  get_bool("packed_scalars", c.packed_scalars);
  c.Validate();
  return c;
}

Tensor NormalizeImages(const Tensor& images01) {
  if (!images01.defined() || images01.dim() != 4 || images01.size(1) % 3 != 0 ||
      images01.size(1) == 0 || !images01.is_floating_point()) {
    throw std::invalid_argument("NormalizeImages: expected a float [B, 3k, H, W] tensor, got " +
                                ShapeString(images01));
  }
  const auto options = images01.options();
  const int64_t groups = images01.size(1) / 3;
  Tensor mean = torch::tensor({0.485, 0.456, 0.406}, options).repeat({groups}).view({1, -1, 1, 1});
  Tensor std = torch::tensor({0.229, 0.224, 0.225}, options).repeat({groups}).view({1, -1, 1, 1});
  return (images01 - mean) / std;
}

struct MbraNetImpl::Parts {
  std::shared_ptr<ImageEncoderImpl> obs_encoder, goal_encoder;
  torch::nn::Linear compress_obs_enc{nullptr}, compress_goal_enc{nullptr};
  Decoder decoder{nullptr};
  torch::nn::Sequential action_predictor{nullptr}, dist_predictor{nullptr};
  torch::nn::Linear pack_scalars{nullptr};  // packed_scalars only
};

MbraNetImpl::MbraNetImpl(const NetConfig& config)
    : config_(Validated(config)), parts_(std::make_shared<Parts>()) {
  Parts& p = *parts_;
  const int d = config_.d_model, f = config_.EncoderOutputFeatures();
  p.obs_encoder = register_module("obs_encoder", MakeEncoder(config_, 3));
  p.goal_encoder = register_module("goal_encoder", MakeEncoder(config_, 6));
  p.compress_obs_enc = register_module("compress_obs_enc", torch::nn::Linear(f, d));
  p.compress_goal_enc = register_module("compress_goal_enc", torch::nn::Linear(f, d));
  p.decoder = register_module(
      "decoder", Decoder(config_, config_.packed_scalars ? kMbraPackedTokens : kMbraTokens));
  p.action_predictor = register_module("action_predictor", Head(32, 32));
  p.dist_predictor = register_module("dist_predictor", Head(32, 1));
  if (config_.packed_scalars) {
    p.pack_scalars =
        register_module("pack_scalars", torch::nn::Linear(2 + 2 * kPastCommands, d));
  }
}

MbraOutput MbraNetImpl::forward(const Tensor& obs, const Tensor& goal_img, const Tensor& robot_size,
                                const Tensor& delay, const Tensor& vel_past) {
  const char* net = "MbraNet";
  CheckInput(obs, "obs", "[B, 18, 96, 96]", {-1, 3 * kContextFrames, kImageSize, kImageSize}, net);
  CheckInput(goal_img, "goal_img", "[B, 3, 96, 96]", {-1, 3, kImageSize, kImageSize}, net);
  CheckInput(robot_size, "robot_size", "[B, 1, 1]", {-1, 1, 1}, net);
  CheckInput(delay, "delay", "[B, 1, 1]", {-1, 1, 1}, net);
  CheckInput(vel_past, "vel_past", "[B, 12, 1]", {-1, 2 * kPastCommands, 1}, net);
  const int64_t b = obs.size(0);
  CheckBatch(goal_img, "goal_img", b, net);
  CheckBatch(robot_size, "robot_size", b, net);
  CheckBatch(delay, "delay", b, net);
  CheckBatch(vel_past, "vel_past", b, net);

  Parts& p = *parts_;
  Tensor obs_tokens = EncodeFrames(*p.obs_encoder, p.compress_obs_enc, obs, config_.half_res_context);
  const int64_t newest = 3 * (kContextFrames - 1);
  Tensor goal_in = torch::cat({obs.slice(1, newest, newest + 3), goal_img}, 1);
  const Tensor goal_tokens = internal::Linear(p.compress_goal_enc, p.goal_encoder->Features(goal_in));
  return Decode(obs_tokens, goal_tokens, robot_size, delay, vel_past);
}

Tensor MbraNetImpl::ObsTokens(const Tensor& frames, FrameRole role) {
  Parts& p = *parts_;
  if (role == FrameRole::kContext && config_.half_res_context && frames.dim() == 4 &&
      frames.size(2) == kImageSize / 2) {
    CheckInput(frames, "frames", "[N, 3, 48, 48]", {-1, 3, kImageSize / 2, kImageSize / 2},
               "MbraNet::ObsTokens");
    return internal::Linear(p.compress_obs_enc, p.obs_encoder->Features(frames));
  }
  CheckInput(frames, "frames", "[N, 3, 96, 96]", {-1, 3, kImageSize, kImageSize},
             "MbraNet::ObsTokens");
  return internal::Linear(p.compress_obs_enc, p.obs_encoder->Features(
      role == FrameRole::kContext && config_.half_res_context
          ? HalfResolution(frames)
          : frames));
}

Tensor MbraNetImpl::GoalTokens(const Tensor& newest_and_goal) {
  CheckInput(newest_and_goal, "newest_and_goal", "[N, 6, 96, 96]", {-1, 6, kImageSize, kImageSize},
             "MbraNet::GoalTokens");
  Parts& p = *parts_;
  return internal::Linear(p.compress_goal_enc, p.goal_encoder->Features(newest_and_goal));
}

MbraOutput MbraNetImpl::ForwardFromTokens(const Tensor& obs_tokens, const Tensor& goal_tokens,
                                          const Tensor& robot_size, const Tensor& delay,
                                          const Tensor& vel_past) {
  const char* net = "MbraNet::ForwardFromTokens";
  const int64_t d = config_.d_model;
  CheckInput(obs_tokens, "obs_tokens", "[B, 6, d_model]", {-1, kContextFrames, d}, net);
  CheckInput(goal_tokens, "goal_tokens", "[B, d_model]", {-1, d}, net);
  CheckInput(robot_size, "robot_size", "[B, 1, 1]", {-1, 1, 1}, net);
  CheckInput(delay, "delay", "[B, 1, 1]", {-1, 1, 1}, net);
  CheckInput(vel_past, "vel_past", "[B, 12, 1]", {-1, 2 * kPastCommands, 1}, net);
  const int64_t b = obs_tokens.size(0);
  CheckBatch(goal_tokens, "goal_tokens", b, net);
  CheckBatch(robot_size, "robot_size", b, net);
  CheckBatch(delay, "delay", b, net);
  CheckBatch(vel_past, "vel_past", b, net);
  return Decode(obs_tokens, goal_tokens, robot_size, delay, vel_past);
}

MbraOutput MbraNetImpl::Decode(const Tensor& obs_tokens, const Tensor& goal_tokens,
                               const Tensor& robot_size, const Tensor& delay,
                               const Tensor& vel_past) {
  Parts& p = *parts_;
  const int64_t b = obs_tokens.size(0), d = config_.d_model;
  const Tensor goal_token = goal_tokens.unsqueeze(1);
  Tensor tokens;
  if (config_.packed_scalars) {
    Tensor scalars = torch::cat({robot_size.reshape({b, 1}), delay.reshape({b, 1}),
                                 vel_past.reshape({b, 2 * kPastCommands})},
                                1);
    tokens = torch::cat({obs_tokens, goal_token, p.pack_scalars(scalars).unsqueeze(1)}, 1);
  } else {
    tokens = torch::cat({obs_tokens, goal_token, robot_size.expand({b, 1, d}),
                         delay.expand({b, 1, d}), vel_past.expand({b, 2 * kPastCommands, d})},
                        1);
  }
  Tensor h = p.decoder(tokens);
  Tensor a = torch::sigmoid(p.action_predictor->forward(h));
  MbraOutput out;
  out.v = config_.max_linear_mps * a.slice(1, 0, kActionSteps);
  out.w = config_.max_angular_rps * 2.0 * (a.slice(1, kActionSteps, 2 * kActionSteps) - 0.5);
  out.dist = p.dist_predictor->forward(h);
  return out;
}

struct LogoNavNetImpl::Parts {
  std::shared_ptr<ImageEncoderImpl> obs_encoder;
  torch::nn::Linear compress_obs_enc{nullptr};
  Decoder decoder{nullptr};
  torch::nn::Sequential action_predictor{nullptr}, local_goal{nullptr};
};

LogoNavNetImpl::LogoNavNetImpl(const NetConfig& config)
    : config_(Validated(config)), parts_(std::make_shared<Parts>()) {
  Parts& p = *parts_;
  const int d = config_.d_model;
  p.obs_encoder = register_module("obs_encoder", MakeEncoder(config_, 3));
  p.compress_obs_enc =
      register_module("compress_obs_enc", torch::nn::Linear(config_.EncoderOutputFeatures(), d));
  p.decoder = register_module("decoder", Decoder(config_, kLogoNavTokens));
  p.action_predictor = register_module("action_predictor", Head(32, 4 * kActionSteps));
  p.local_goal = register_module("local_goal", Head(4, d));
}

Tensor LogoNavNetImpl::raw_actions(const Tensor& obs, const Tensor& goal_pose) {
  const char* net = "LogoNavNet";
  CheckInput(obs, "obs", "[B, 18, 96, 96]", {-1, 3 * kContextFrames, kImageSize, kImageSize}, net);
  CheckInput(goal_pose, "goal_pose", "[B, 4]", {-1, 4}, net);
  CheckBatch(goal_pose, "goal_pose", obs.size(0), net);
  Parts& p = *parts_;
  Tensor obs_tokens = EncodeFrames(*p.obs_encoder, p.compress_obs_enc, obs, config_.half_res_context);
  return RawActionsFromTokens(obs_tokens, goal_pose);
}

Tensor LogoNavNetImpl::FrameTokens(const Tensor& frames, FrameRole role) {
  CheckInput(frames, "frames", "[N, 3, 96, 96]", {-1, 3, kImageSize, kImageSize},
             "LogoNavNet::FrameTokens");
  Parts& p = *parts_;
  // EncodeFrames's two paths, one role at a time.
  if (role == FrameRole::kContext && config_.half_res_context) {
    return internal::Linear(p.compress_obs_enc, 
        p.obs_encoder->Features(HalfResolution(frames)));
  }
  return internal::Linear(p.compress_obs_enc, p.obs_encoder->Features(frames));
}

Tensor LogoNavNetImpl::RawActionsFromTokens(const Tensor& obs_tokens, const Tensor& goal_pose) {
  const char* net = "LogoNavNet::RawActionsFromTokens";
  const int64_t d = config_.d_model;
  CheckInput(obs_tokens, "obs_tokens", "[B, 6, d_model]", {-1, kContextFrames, d}, net);
  CheckInput(goal_pose, "goal_pose", "[B, 4]", {-1, 4}, net);
  CheckBatch(goal_pose, "goal_pose", obs_tokens.size(0), net);
  Parts& p = *parts_;
  Tensor goal_token = p.local_goal->forward(goal_pose).unsqueeze(1);
  Tensor h = p.decoder(torch::cat({obs_tokens, goal_token}, 1));
  return p.action_predictor->forward(h).reshape({obs_tokens.size(0), kActionSteps, 4});
}

Tensor LogoNavNetImpl::forward(const Tensor& obs, const Tensor& goal_pose) {
  return LogoNavActionsFromRaw(raw_actions(obs, goal_pose));
}

Tensor LogoNavActionsFromRaw(const Tensor& raw) {
  if (!raw.defined() || raw.dim() != 3 || raw.size(2) != 4) {
    throw std::invalid_argument("LogoNavActionsFromRaw: expected [B, N, 4], got " +
                                ShapeString(raw));
  }
  Tensor xy = torch::cumsum(raw.slice(2, 0, 2), 1);
  Tensor cs = F::normalize(raw.slice(2, 2, 4), F::NormalizeFuncOptions().p(2).dim(-1).eps(1e-12));
  return torch::cat({xy, cs}, 2);
}

std::int64_t CountParameters(const torch::nn::Module& module) {
  std::int64_t n = 0;
  for (const auto& p : module.parameters()) {
    if (p.defined()) n += p.numel();
  }
  return n;
}

namespace internal {

std::vector<std::array<int, 4>> EfficientNetB0Paddings(int image_size) {
  if (image_size <= 0) {
    throw std::invalid_argument("EfficientNetB0Paddings: image_size must be positive");
  }
  std::vector<std::array<int, 4>> pads;
  auto [lo, hi] = SamePad(image_size, 3, 2);
  pads.push_back({lo, hi, lo, hi});
  int size = (image_size + 1) / 2;
  for (const StageArgs& stage : kB0Stages) {
    for (int r = 0; r < stage.repeats; ++r) {
      const int stride = r == 0 ? stage.stride : 1;
      auto [l, h] = SamePad(size, stage.kernel, stride);
      pads.push_back({l, h, l, h});
      size = (size + stride - 1) / stride;
    }
  }
  return pads;
}

}  // namespace internal
}  // namespace erz::nav
