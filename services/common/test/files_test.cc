// Whole-file reads and durable atomic writes (common/files.h).
#include "common/files.h"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

namespace erz {
namespace {

namespace fs = std::filesystem;

class FilesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("erz_files_test_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

TEST_F(FilesTest, ReadFileReturnsEveryByte) {
  const std::string bytes = std::string("a\0b\n", 4) + std::string(200000, 'x');
  std::ofstream(dir_ / "f", std::ios::binary) << bytes;
  EXPECT_EQ(ReadFile(dir_ / "f"), bytes);
  std::ofstream(dir_ / "empty");
  EXPECT_EQ(ReadFile(dir_ / "empty"), "");
}

TEST_F(FilesTest, ReadFileNamesThePathItCannotRead) {
  for (const fs::path& p : {dir_ / "missing", dir_}) {
    try {
      ReadFile(p);
      FAIL() << p;
    } catch (const std::runtime_error& e) {
      EXPECT_EQ(std::string(e.what()).rfind("cannot read " + p.string() + ": ", 0), 0u) << e.what();
    }
  }
}

TEST_F(FilesTest, WriteFileAtomicReplacesWholeAndLeavesNoTemp) {
  const fs::path p = dir_ / "state.json";
  WriteFileAtomic(p, "first");
  WriteFileAtomic(p, "second");
  EXPECT_EQ(ReadFile(p), "second");
  int entries = 0;
  for (const auto& e : fs::directory_iterator(dir_)) {
    ++entries;
    EXPECT_FALSE(IsAtomicWriteTemp(e.path())) << e.path();
  }
  EXPECT_EQ(entries, 1);
}

TEST_F(FilesTest, AtomicFileWriterShowsNothingUntilCommitAndCleansUpWithout) {
  const fs::path p = dir_ / "weights.bin";
  WriteFileAtomic(p, "old");
  {
    AtomicFileWriter w(p);
    w.Write("new ");
    w.Write(std::string(100000, 'w'));
    EXPECT_EQ(ReadFile(p), "old") << "visible before Commit";
    w.Commit();
    EXPECT_THROW(w.Write("more"), std::logic_error);
  }
  EXPECT_EQ(ReadFile(p), "new " + std::string(100000, 'w'));
  {
    AtomicFileWriter abandoned(p);
    abandoned.Write("half");
  }  // an exception on the way: no Commit
  EXPECT_EQ(ReadFile(p), "new " + std::string(100000, 'w'));
  int entries = 0;
  for (const auto& e : fs::directory_iterator(dir_)) {
    ++entries;
    EXPECT_FALSE(IsAtomicWriteTemp(e.path())) << e.path();
  }
  EXPECT_EQ(entries, 1);
}

TEST_F(FilesTest, WriteFileAtomicUsesTheMode) {
  const fs::path p = dir_ / "key.pem";
  WriteFileAtomic(p, "secret", 0600);
  struct stat st {};
  ASSERT_EQ(::stat(p.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u);
}

TEST_F(FilesTest, WriteFileAtomicFailsNamingThePath) {
  const fs::path p = dir_ / "no" / "such" / "dir";
  try {
    WriteFileAtomic(p, "x");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_EQ(std::string(e.what()).rfind("WriteFileAtomic(" + p.string() + "): ", 0), 0u)
        << e.what();
  }
}

TEST_F(FilesTest, IsAtomicWriteTempKnowsItsNames) {
  EXPECT_TRUE(IsAtomicWriteTemp(dir_ / ".state.json.tmp-0123456789abcdef"));
  EXPECT_FALSE(IsAtomicWriteTemp(dir_ / "state.json"));
  EXPECT_FALSE(IsAtomicWriteTemp(dir_ / ".state.json.tmp-0123"));
  EXPECT_FALSE(IsAtomicWriteTemp(dir_ / "state.json.tmp-0123456789abcdef"));
  EXPECT_FALSE(IsAtomicWriteTemp(dir_ / ".tmp-0123456789abcdeg"));
}

TEST_F(FilesTest, FsyncDirectoryThrowsForAMissingDirectory) {
  EXPECT_NO_THROW(FsyncDirectory(dir_));
  EXPECT_THROW(FsyncDirectory(dir_ / "missing"), std::runtime_error);
}

}  // namespace
}  // namespace erz
