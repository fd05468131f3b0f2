// Fuzzes the state_dict reader (nav/state_dict.h's ReadStateDict): the pickle of a torch.save
// file (its data.pkl), which the project's own unpickler reads (a model file comes from the
// registry, a training host or the authors' release). The input is data.pkl; the harness puts it
// into a torch.save zip archive (libtorch's writer, as SaveStateDict does) beside sixteen storage
// records data/0 .. data/15 of 4096 bytes each (1024 float32, 512 float64 / int64, 4096 uint8 /
// bool elements), and reads the file back.
// Invariants: a refusal is std::invalid_argument (never another exception, never a crash); what
// is accepted is a list of named, defined, CPU tensors whose every element lies inside its
// record (reading each tensor's sum touches them all).
#include <unistd.h>

#include <caffe2/serialize/inline_container.h>
#include <torch/torch.h>

#include <cstdlib>
#include <filesystem>
#include <stdexcept>
#include <string>

#include "fuzz_check.h"
#include "nav/state_dict.h"

namespace {

constexpr int kRecords = 16;
constexpr std::size_t kRecordBytes = 4096;

const std::string& ArchivePath() {
  static const std::string path = [] {
    const char* tmp = std::getenv("TMPDIR");
    return std::string(tmp && *tmp ? tmp : "/tmp") + "/erz_state_dict_fuzz_" +
           std::to_string(::getpid()) + ".pt";
  }();
  return path;
}

void WriteArchive(const uint8_t* pkl, size_t size) {
  static const std::string record(kRecordBytes, '\x01');
  caffe2::serialize::PyTorchStreamWriter writer(ArchivePath());
  writer.writeRecord("data.pkl", pkl, size);
  for (int k = 0; k < kRecords; ++k) {
    writer.writeRecord("data/" + std::to_string(k), record.data(), record.size());
  }
  writer.writeEndOfFile();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const bool once = [] {
    torch::set_num_threads(1);
    // The path first: the exit handler runs before the path's destructor only if the path was
    // made before the handler was registered.
    (void)ArchivePath();
    std::atexit([] { std::filesystem::remove(ArchivePath()); });
    return true;
  }();
  (void)once;
  WriteArchive(data, size);
  std::vector<std::pair<std::string, torch::Tensor>> entries;
  try {
    entries = erz::nav::ReadStateDict(ArchivePath());
  } catch (const std::invalid_argument&) {
    return 0;
  }
  for (const auto& [name, tensor] : entries) {
    FUZZ_CHECK(tensor.defined());
    FUZZ_CHECK(tensor.device().is_cpu());
    // Every element is read: one outside its record would be an out-of-bounds read (ASan).
    if (tensor.numel() > 0 && tensor.scalar_type() != torch::kBool) {
      (void)tensor.to(torch::kDouble).sum().item<double>();
    }
  }
  return 0;
}
