#include "core/policy/vla_net.h"

#include <cmath>
#include <cstring>

#include "absl/strings/str_cat.h"

namespace flare::policy::internal {

int64_t TorchAdapter::MemoryBytes() const {
  int64_t n = 0;
  for (const auto& [m, w] : modules) n += (w.A.numel() + w.B.numel()) * static_cast<int64_t>(sizeof(float));
  return n;
}

torch::Tensor LoraLinear(const torch::Tensor& x, const torch::Tensor& W, const torch::Tensor& b,
                         const std::string& module, const std::vector<AdapterRows>& adapters, bool training) {
  torch::Tensor y = torch::addmm(b, x, W.t());
  for (const AdapterRows& g : adapters) {
    if (g.adapter == nullptr) continue;
    auto it = g.adapter->modules.find(module);
    if (it == g.adapter->modules.end()) continue;
    const LoraWeights& w = it->second;
    if (!g.rows.defined()) {
      torch::Tensor xin = (training && g.adapter->dropout > 0) ? torch::dropout(x, g.adapter->dropout, true) : x;
      y = y + g.adapter->scaling * torch::matmul(torch::matmul(xin, w.A.t()), w.B.t());
    } else {
      torch::Tensor xs = x.index_select(0, g.rows);
      if (training && g.adapter->dropout > 0) xs = torch::dropout(xs, g.adapter->dropout, true);
      torch::Tensor delta = g.adapter->scaling * torch::matmul(torch::matmul(xs, w.A.t()), w.B.t());
      y = y.index_add(0, g.rows, delta);
    }
  }
  return y;
}

void VlaNet::AddLinear(const std::string& module, int64_t in, int64_t out) {
  // PyTorch's nn.Linear initialisation: U(-1/sqrt(in), 1/sqrt(in)) for weight and bias.
  const double bound = 1.0 / std::sqrt(static_cast<double>(in));
  params_[module + ".weight"] = (torch::rand({out, in}) * 2 - 1) * bound;
  params_[module + ".bias"] = (torch::rand({out}) * 2 - 1) * bound;
}

void VlaNet::AddConv(const std::string& module, int64_t in, int64_t out, int64_t kernel) {
  // PyTorch's nn.Conv2d initialisation: U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
  const double bound = 1.0 / std::sqrt(static_cast<double>(in * kernel * kernel));
  params_[module + ".weight"] = (torch::rand({out, in, kernel, kernel}) * 2 - 1) * bound;
  params_[module + ".bias"] = (torch::rand({out}) * 2 - 1) * bound;
}

void VlaNet::AddLayerNorm(const std::string& module, int64_t dim) {
  params_[module + ".weight"] = torch::ones({dim});
  params_[module + ".bias"] = torch::zeros({dim});
}

VlaNet::VlaNet(const ModelConfig& c) : config_(c) {
  torch::NoGradGuard no_grad;
  const int64_t H = c.hidden, D = c.lang_dim;
  const int64_t n_cam = c.obs_mode == "rgb" ? static_cast<int64_t>(c.cameras.size()) : 0;
  for (const std::string& cam : n_cam ? c.cameras : std::vector<std::string>()) {
    const std::string p = absl::StrCat("rgb.", cam, ".");
    AddConv(p + "conv0", 3, 16, 5);
    AddConv(p + "conv1", 16, 32, 3);
    AddConv(p + "conv2", 32, 32, 3);
    AddLinear(p + "fc", 64, kImageFeaturesPerCamera);
  }
  AddLinear("obs_enc.fc0", c.FeatureDim() + n_cam * kImageFeaturesPerCamera, H);
  AddLinear("obs_enc.fc1", H, H);
  params_["lang.embed.weight"] = torch::randn({c.vocab_size, D}) * 0.02;
  params_["lang.pos.weight"] = torch::randn({c.max_tokens, D}) * 0.02;
  for (int l = 0; l < c.lang_layers; ++l) {
    const std::string p = absl::StrCat("lang.layers.", l, ".");
    AddLayerNorm(p + "ln1", D);
    AddLinear(p + "attn.qkv", D, 3 * D);
    AddLinear(p + "attn.proj", D, D);
    AddLayerNorm(p + "ln2", D);
    AddLinear(p + "mlp.fc0", D, 2 * D);
    AddLinear(p + "mlp.fc1", 2 * D, D);
  }
  AddLayerNorm("lang.ln_f", D);
  AddLinear("lang.out", D, H);
  AddLinear("trunk.fc0", 2 * H + c.FlowInputDim(), H);
  AddLinear("trunk.fc1", H, H);
  AddLinear("head.fc0", H, H);
  AddLinear("head.out", H, static_cast<int64_t>(c.chunk) * c.action_dim);
  // A small output layer starts the chunk near the mean action.
  params_["head.out.weight"].mul_(0.1);
  params_["head.out.bias"].zero_();
}

std::vector<torch::Tensor> VlaNet::ParameterList() const {
  std::vector<torch::Tensor> out;
  for (const auto& [n, t] : params_) out.push_back(t);
  return out;
}

std::map<std::string, std::pair<int64_t, int64_t>> VlaNet::LoraShapes() const {
  std::map<std::string, std::pair<int64_t, int64_t>> out;
  for (const auto& m : ModelConfig::LoraTargets()) {
    const auto& w = params_.at(m + ".weight");
    out[m] = {w.size(0), w.size(1)};
  }
  return out;
}

torch::Tensor VlaNet::Linear(const std::string& module, const torch::Tensor& x, const std::vector<AdapterRows>& adapters,
                             bool training) const {
  const torch::Tensor& b = params_.at(module + ".bias");
  if (merged_ != nullptr && adapters.size() == 1 && adapters[0].adapter == merged_ && !adapters[0].rows.defined()) {
    auto it = merged_weights_.find(module);
    if (it != merged_weights_.end()) return torch::addmm(b, x, it->second.t());
    return torch::addmm(b, x, params_.at(module + ".weight").t());
  }
  return LoraLinear(x, params_.at(module + ".weight"), b, module, adapters, training);
}

torch::Tensor VlaNet::EncodeInstruction(const torch::Tensor& tokens) const {
  const int64_t B = tokens.size(0), T = tokens.size(1), D = config_.lang_dim, nh = config_.lang_heads;
  const torch::Tensor pad = tokens.eq(0);  // [B, T]
  torch::Tensor x = torch::embedding(params_.at("lang.embed.weight"), tokens) +
                    params_.at("lang.pos.weight").slice(0, 0, T).unsqueeze(0);
  const std::vector<AdapterRows> none;
  auto P = [&](const std::string& n) -> const torch::Tensor& { return params_.at(n); };
  for (int l = 0; l < config_.lang_layers; ++l) {
    const std::string p = absl::StrCat("lang.layers.", l, ".");
    torch::Tensor h = torch::layer_norm(x, {D}, P(p + "ln1.weight"), P(p + "ln1.bias"));
    torch::Tensor qkv = torch::matmul(h, P(p + "attn.qkv.weight").t()) + P(p + "attn.qkv.bias");
    auto parts = qkv.view({B, T, 3, nh, D / nh}).permute({2, 0, 3, 1, 4});  // [3, B, nh, T, dh]
    torch::Tensor scores = torch::matmul(parts[0], parts[1].transpose(-2, -1)) / std::sqrt(static_cast<double>(D / nh));
    scores = scores.masked_fill(pad.view({B, 1, 1, T}), -1e9);
    torch::Tensor att = torch::matmul(torch::softmax(scores, -1), parts[2]);  // [B, nh, T, dh]
    att = att.transpose(1, 2).reshape({B, T, D});
    x = x + torch::matmul(att, P(p + "attn.proj.weight").t()) + P(p + "attn.proj.bias");
    h = torch::layer_norm(x, {D}, P(p + "ln2.weight"), P(p + "ln2.bias"));
    h = torch::gelu(torch::matmul(h, P(p + "mlp.fc0.weight").t()) + P(p + "mlp.fc0.bias"));
    x = x + torch::matmul(h, P(p + "mlp.fc1.weight").t()) + P(p + "mlp.fc1.bias");
  }
  x = torch::layer_norm(x, {D}, P("lang.ln_f.weight"), P("lang.ln_f.bias"));
  const torch::Tensor keep = pad.logical_not().to(torch::kFloat).unsqueeze(-1);  // [B, T, 1]
  torch::Tensor pooled = (x * keep).sum(1) / keep.sum(1).clamp_min(1.0);
  return torch::matmul(pooled, P("lang.out.weight").t()) + P("lang.out.bias");
}

torch::Tensor VlaNet::EncodeImages(const torch::Tensor& images) const {
  const int64_t B = images.size(0);
  auto P = [&](const std::string& n) -> const torch::Tensor& { return params_.at(n); };
  std::vector<torch::Tensor> out;
  for (size_t i = 0; i < config_.cameras.size(); ++i) {
    const std::string p = absl::StrCat("rgb.", config_.cameras[i], ".");
    torch::Tensor x = images.select(1, static_cast<int64_t>(i)) - 0.5;  // [B, 3, S, S]
    x = torch::relu(torch::conv2d(x, P(p + "conv0.weight"), P(p + "conv0.bias"), 2));
    x = torch::relu(torch::conv2d(x, P(p + "conv1.weight"), P(p + "conv1.bias"), 2));
    x = torch::conv2d(x, P(p + "conv2.weight"), P(p + "conv2.bias"), 1);
    // Spatial softmax: each channel's attention over the image, as its expected (x, y) in [-1, 1].
    const int64_t Ch = x.size(1), h = x.size(2), w = x.size(3);
    torch::Tensor att = torch::softmax(x.reshape({B, Ch, h * w}), -1);
    torch::Tensor gx = torch::linspace(-1, 1, w).repeat({h});
    torch::Tensor gy = torch::linspace(-1, 1, h).repeat_interleave(w);
    torch::Tensor keypoints = torch::cat({(att * gx).sum(-1), (att * gy).sum(-1)}, 1);  // [B, 2 Ch]
    out.push_back(torch::gelu(torch::addmm(P(p + "fc.bias"), keypoints, P(p + "fc.weight").t())));
  }
  return torch::cat(out, 1);
}

torch::Tensor ImagesToTensor(const uint8_t* pixels, int64_t rows, const ModelConfig& c) {
  const int64_t C = static_cast<int64_t>(c.cameras.size()), S = c.image_size;
  return torch::from_blob(const_cast<uint8_t*>(pixels), {rows, C, S, S, 3}, torch::kByte)
             .permute({0, 1, 4, 2, 3})
             .to(torch::kFloat)
             .div_(255.0)
             .contiguous();
}

torch::Tensor VlaNet::Forward(const torch::Tensor& features_n, const torch::Tensor& lang,
                              const std::vector<AdapterRows>& adapters, bool training) const {
  return Forward(features_n, torch::Tensor(), lang, adapters, training);
}

torch::Tensor VlaNet::Forward(const torch::Tensor& features_n, const torch::Tensor& images, const torch::Tensor& lang,
                              const std::vector<AdapterRows>& adapters, bool training) const {
  return Forward(features_n, images, lang, adapters, training, torch::Tensor());
}

torch::Tensor FlowTimeEmbedding(const torch::Tensor& t) {
  const int64_t half = ModelConfig::kFlowTimeFeatures / 2;
  // Frequencies 1 .. 1000 rad per unit time, geometrically spaced.
  torch::Tensor freq = torch::exp(torch::linspace(0.0, std::log(1000.0), half)).unsqueeze(0);  // [1, half]
  torch::Tensor arg = t * freq;
  return torch::cat({torch::sin(arg), torch::cos(arg)}, 1);
}

torch::Tensor VlaNet::EncodeObservation(const torch::Tensor& features_n, const torch::Tensor& images,
                                        bool training) const {
  const std::vector<AdapterRows> none;
  torch::Tensor obs = images.defined() ? torch::cat({features_n, EncodeImages(images)}, 1) : features_n;
  torch::Tensor o = torch::gelu(Linear("obs_enc.fc0", obs, none, training));
  return torch::gelu(Linear("obs_enc.fc1", o, none, training));
}

torch::Tensor VlaNet::Decode(const torch::Tensor& o, const torch::Tensor& lang, const torch::Tensor& flow_in,
                             const std::vector<AdapterRows>& adapters, bool training) const {
  torch::Tensor in = flow_in.defined() ? torch::cat({o, lang, flow_in}, 1) : torch::cat({o, lang}, 1);
  torch::Tensor h = torch::gelu(Linear("trunk.fc0", in, adapters, training));
  h = h + torch::gelu(Linear("trunk.fc1", h, adapters, training));
  torch::Tensor g = torch::gelu(Linear("head.fc0", h, adapters, training));
  return Linear("head.out", g, adapters, training);
}

torch::Tensor VlaNet::Forward(const torch::Tensor& features_n, const torch::Tensor& images, const torch::Tensor& lang,
                              const std::vector<AdapterRows>& adapters, bool training, const torch::Tensor& noise) const {
  const torch::Tensor o = EncodeObservation(features_n, images, training);
  if (config_.head != "flow") return Decode(o, lang, torch::Tensor(), adapters, training);
  // Euler integration of the learned velocity from noise (t = 0) to an action chunk (t = 1).
  const int64_t B = features_n.size(0), n = config_.flow_steps;
  torch::Tensor x = noise.defined() ? noise : torch::zeros({B, static_cast<int64_t>(config_.chunk) * config_.action_dim});
  const double dt = 1.0 / static_cast<double>(n);
  for (int64_t i = 0; i < n; ++i) {
    const torch::Tensor t = torch::full({B, 1}, static_cast<double>(i) * dt);
    x = x + dt * Decode(o, lang, torch::cat({x, FlowTimeEmbedding(t)}, 1), adapters, training);
  }
  return x;
}

torch::Tensor VlaNet::Loss(const torch::Tensor& features_n, const torch::Tensor& images, const torch::Tensor& lang,
                           const torch::Tensor& target_n, const torch::Tensor& weight,
                           const std::vector<AdapterRows>& adapters, bool training) const {
  const torch::Tensor denom = weight.sum().clamp_min(1.0);
  if (config_.head != "flow") {
    torch::Tensor pred = Forward(features_n, images, lang, adapters, training, torch::Tensor());
    return ((pred - target_n).abs() * weight).sum() / denom;
  }
  // Conditional flow matching with the straight path x_t = t a + (1 - t) eps, whose velocity is a - eps.
  const torch::Tensor o = EncodeObservation(features_n, images, training);
  const torch::Tensor eps = torch::randn_like(target_n);
  const torch::Tensor t = torch::rand({target_n.size(0), 1});
  const torch::Tensor x_t = t * target_n + (1 - t) * eps;
  torch::Tensor v = Decode(o, lang, torch::cat({x_t, FlowTimeEmbedding(t)}, 1), adapters, training);
  return ((v - (target_n - eps)).pow(2) * weight).sum() / denom;
}

void VlaNet::Merge(const TorchAdapter* adapter) {
  torch::NoGradGuard no_grad;
  merged_weights_.clear();
  merged_ = adapter;
  if (adapter == nullptr) return;
  for (const auto& [m, w] : adapter->modules) {
    merged_weights_[m] = params_.at(m + ".weight") + adapter->scaling * torch::matmul(w.B, w.A);
  }
}

void VlaNet::Unmerge() {
  merged_weights_.clear();
  merged_ = nullptr;
}

RawTensor ToRaw(const torch::Tensor& t) {
  torch::Tensor c = t.detach().to(torch::kFloat).contiguous();
  RawTensor r;
  r.dtype = DType::kF32;
  r.shape.assign(c.sizes().begin(), c.sizes().end());
  r.data.resize(c.numel() * 4);
  if (c.numel()) std::memcpy(r.data.data(), c.data_ptr<float>(), r.data.size());
  return r;
}

absl::StatusOr<torch::Tensor> FromRaw(const RawTensor& raw) {
  auto v = raw.ToF32();
  if (!v.ok()) return v.status();
  torch::Tensor t = torch::empty(raw.shape, torch::kFloat);
  if (t.numel()) std::memcpy(t.data_ptr<float>(), v->data(), v->size() * 4);
  return t;
}

SafetensorsFile VlaNet::ToSafetensors() const {
  SafetensorsFile f;
  f.metadata["format"] = "pt";
  for (const auto& [n, t] : params_) f.tensors[n] = ToRaw(t);
  return f;
}

absl::Status VlaNet::FromSafetensors(const SafetensorsFile& file) {
  for (const auto& [n, raw] : file.tensors) {
    if (!params_.count(n)) return absl::InvalidArgumentError(absl::StrCat("unexpected tensor '", n, "' in the model file"));
  }
  std::map<std::string, torch::Tensor> loaded;
  for (const auto& [n, t] : params_) {
    auto it = file.tensors.find(n);
    if (it == file.tensors.end()) return absl::InvalidArgumentError(absl::StrCat("model file lacks tensor '", n, "'"));
    if (std::vector<int64_t>(t.sizes().begin(), t.sizes().end()) != it->second.shape) {
      return absl::InvalidArgumentError(absl::StrCat("tensor '", n, "' has the wrong shape for this config"));
    }
    auto v = FromRaw(it->second);
    if (!v.ok()) return absl::InvalidArgumentError(absl::StrCat("tensor '", n, "': ", v.status().message()));
    loaded[n] = *v;
  }
  params_ = std::move(loaded);
  Unmerge();
  return absl::OkStatus();
}

absl::StatusOr<TorchAdapter> FromLoraAdapter(const LoraAdapter& adapter, const VlaNet& net) {
  if (auto s = CheckAdapterFits(adapter, net.LoraShapes()); !s.ok()) return s;
  TorchAdapter t;
  t.r = adapter.config.r;
  t.scaling = adapter.config.scaling();
  t.dropout = adapter.config.lora_dropout;
  for (const auto& [m, f] : adapter.modules) {
    LoraWeights w;
    w.A = torch::from_blob(const_cast<float*>(f.A.data()), {t.r, f.in}, torch::kFloat).clone();
    w.B = torch::from_blob(const_cast<float*>(f.B.data()), {f.out, t.r}, torch::kFloat).clone();
    t.modules[m] = w;
  }
  return t;
}

LoraAdapter ToLoraAdapter(const TorchAdapter& adapter, const LoraConfig& config) {
  LoraAdapter out;
  out.config = config;
  for (const auto& [m, w] : adapter.modules) {
    LoraFactors f;
    torch::Tensor A = w.A.detach().contiguous(), B = w.B.detach().contiguous();
    f.in = A.size(1);
    f.out = B.size(0);
    f.A.assign(A.data_ptr<float>(), A.data_ptr<float>() + A.numel());
    f.B.assign(B.data_ptr<float>(), B.data_ptr<float>() + B.numel());
    out.modules[m] = std::move(f);
  }
  return out;
}

TorchAdapter NewTrainableAdapter(const VlaNet& net, const std::vector<std::string>& targets, int r, double alpha,
                                 double dropout) {
  torch::NoGradGuard no_grad;
  TorchAdapter t;
  t.r = r;
  t.scaling = alpha / r;
  t.dropout = dropout;
  const auto shapes = net.LoraShapes();
  for (const auto& m : targets) {
    const auto [out, in] = shapes.at(m);
    const double bound = 1.0 / std::sqrt(static_cast<double>(in));  // kaiming_uniform(a=sqrt(5))
    LoraWeights w;
    w.A = ((torch::rand({r, in}) * 2 - 1) * bound).set_requires_grad(true);
    w.B = torch::zeros({out, r}).set_requires_grad(true);
    t.modules[m] = w;
  }
  return t;
}

}  // namespace flare::policy::internal
