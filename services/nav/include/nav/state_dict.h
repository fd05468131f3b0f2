// State dicts: a module's parameters and buffers by dotted name, saved and loaded in PyTorch's
// own format (torch.save(model.state_dict()): a zip with a pickled dict of tensors), so files
// move both ways between this code and Python. Saving then loading is bit-exact.
//
// Why not torch::pickle_save/pickle_load: libtorch 1.13's unpickler turns a pickled
// collections.OrderedDict into None, so it cannot read what torch.save(model.state_dict())
// writes, and pickle_save wraps its dict in torch.jit._pickle.restore_type_tag, which Python's
// weights-only loader refuses. Both directions are therefore written here on libtorch's zip
// reader/writer (caffe2::serialize) with a small pickle subset: protocol 2, an OrderedDict of
// torch._utils._rebuild_tensor_v2 over typed storages, as torch.save writes it.
#pragma once

#include <filesystem>
#include <string>
#include <utility>
#include <vector>

#include <torch/torch.h>

namespace erz::nav {

// name -> tensor (parameters and buffers, including BatchNorm's num_batches_tracked), in
// PyTorch's state_dict order: each module's own parameters, then its own buffers, then its
// children in registration order, recursively. The tensors alias the module's.
std::vector<std::pair<std::string, torch::Tensor>> StateDict(const torch::nn::Module& module);

// Writes the state dict as torch.save(module.state_dict()) would (an OrderedDict, without the
// _metadata attribute; tensors copied to CPU, contiguous), to `path` through a temporary file
// and rename. Readable by torch.load in Python, weights_only=True included. Throws
// std::runtime_error naming the path on failure (the temporary file is removed).
void SaveStateDict(const torch::nn::Module& module, const std::filesystem::path& path);

// Reads a state dict file (torch.save zip format, as above, or one written by
// torch::pickle_save) into (name, CPU tensor) pairs in file order. Throws std::runtime_error
// naming the path when it cannot be read, std::invalid_argument naming the path and the problem
// when it is not a dict of tensors (legacy non-zip torch.save files included).
std::vector<std::pair<std::string, torch::Tensor>> ReadStateDict(const std::filesystem::path& path);

struct LoadReport {
  std::vector<std::string> loaded;      // file order
  std::vector<std::string> missing;     // in the module, not in the file (nor ignored)
  std::vector<std::string> unexpected;  // in the file, not in the module (nor ignored)
  std::vector<std::string> ignored;     // in the file, matched an ignore prefix
};

struct LoadOptions {
  // strict: any missing or unexpected name (after ignores) throws.
  bool strict = true;
  // Names starting with one of these are neither loaded nor reported missing/unexpected, e.g.
  // {"decoder.sa_layer.", "obs_encoder._fc."}; module entries they match keep their values.
  std::vector<std::string> ignore_prefixes;
};

// Reads a state dict file (ReadStateDict) and copies every tensor into the module's
// parameter/buffer of the same name (no grad; to the module tensor's device). Throws
// std::invalid_argument naming the entry on a shape or dtype mismatch (always, strict or not),
// and under strict naming the missing/unexpected entries; plus ReadStateDict's errors. Nothing
// is copied when it throws.
LoadReport LoadStateDict(torch::nn::Module& module, const std::filesystem::path& path,
                         const LoadOptions& options = {});

}  // namespace erz::nav
