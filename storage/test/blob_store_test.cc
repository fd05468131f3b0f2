// Tests for the content-addressed blob store.
#include "storage/blob_store.h"

#include <gtest/gtest.h>

#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "storage/errors.h"
#include "test_dir.h"

namespace erz::storage {
namespace {

namespace fs = std::filesystem;

TEST(Sha256Test, KnownVectors) {
  EXPECT_EQ(Sha256Hex(std::string_view("")),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  EXPECT_EQ(Sha256Hex(std::string_view("abc")),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  std::vector<std::uint8_t> abc = {'a', 'b', 'c'};
  EXPECT_EQ(Sha256Hex(abc), Sha256Hex(std::string_view("abc")));
}

TEST(Sha256Test, IsSha256Hex) {
  EXPECT_TRUE(IsSha256Hex(std::string(64, 'a')));
  EXPECT_FALSE(IsSha256Hex(std::string(63, 'a')));
  EXPECT_FALSE(IsSha256Hex(std::string(64, 'A')));
  EXPECT_FALSE(IsSha256Hex(std::string(63, 'a') + "g"));
  EXPECT_FALSE(IsSha256Hex("../../etc/passwd"));
}

TEST(BlobStoreTest, PutGetRoundTripAndLayout) {
  testing::TempDir dir;
  BlobStore blobs(dir.path() / "blobs");
  std::string bytes = "frame bytes \x00\x01\x02 with a NUL";
  bytes.push_back('\0');
  std::string sha = blobs.Put(bytes);
  EXPECT_EQ(sha, Sha256Hex(bytes));
  EXPECT_TRUE(blobs.Has(sha));
  std::vector<std::uint8_t> got = blobs.Get(sha);
  EXPECT_EQ(std::string(got.begin(), got.end()), bytes);
  EXPECT_EQ(blobs.Path(sha), dir.path() / "blobs" / sha.substr(0, 2) / sha.substr(2, 2) / sha);
  EXPECT_TRUE(fs::is_regular_file(blobs.Path(sha)));
  EXPECT_TRUE(blobs.Verify(sha));
  // No temp files left behind.
  EXPECT_TRUE(fs::is_empty(dir.path() / "blobs" / "tmp"));
}

TEST(BlobStoreTest, EmptyBlob) {
  testing::TempDir dir;
  BlobStore blobs(dir.path());
  std::string sha = blobs.Put(std::string_view());
  EXPECT_TRUE(blobs.Get(sha).empty());
  EXPECT_TRUE(blobs.Verify(sha));
}

TEST(BlobStoreTest, DedupeSameBytesStoredOnce) {
  testing::TempDir dir;
  BlobStore blobs(dir.path());
  std::string a = blobs.Put(std::string_view("same"));
  auto mtime = fs::last_write_time(blobs.Path(a));
  std::string b = blobs.Put(std::string_view("same"));
  EXPECT_EQ(a, b);
  EXPECT_EQ(fs::last_write_time(blobs.Path(a)), mtime);
  std::string c = blobs.Put(std::string_view("other"));
  EXPECT_NE(a, c);
  std::size_t files = 0;
  for (auto& e : fs::recursive_directory_iterator(dir.path())) files += e.is_regular_file();
  EXPECT_EQ(files, 2u);
}

TEST(BlobStoreTest, PutFileStreamsAndMatchesPut) {
  testing::TempDir dir;
  BlobStore blobs(dir.path() / "blobs");
  // Larger than the 1 MiB read block, so it is read in pieces.
  std::string big(3 * (1 << 20) + 17, '\0');
  for (std::size_t i = 0; i < big.size(); ++i) big[i] = static_cast<char>((i * 131) % 251);
  fs::path src = dir.path() / "segment.ts";
  std::ofstream(src, std::ios::binary).write(big.data(), static_cast<std::streamsize>(big.size()));
  std::string sha = blobs.PutFile(src);
  EXPECT_EQ(sha, Sha256Hex(big));
  EXPECT_EQ(Sha256HexOfFile(src), sha);
  EXPECT_TRUE(fs::exists(src));  // source untouched
  EXPECT_EQ(blobs.Get(sha).size(), big.size());
  EXPECT_EQ(blobs.Put(big), sha);
  EXPECT_THROW(blobs.PutFile(dir.path() / "missing.ts"), StorageError);
}

TEST(BlobStoreTest, MissingAndMalformedHashes) {
  testing::TempDir dir;
  BlobStore blobs(dir.path());
  std::string absent = Sha256Hex(std::string_view("never stored"));
  EXPECT_FALSE(blobs.Has(absent));
  EXPECT_FALSE(blobs.Verify(absent));
  EXPECT_THROW(blobs.Get(absent), NotFoundError);
  EXPECT_FALSE(blobs.Remove(absent));
  EXPECT_THROW(blobs.Get("nothex"), std::invalid_argument);
  EXPECT_THROW(blobs.Has("../x"), std::invalid_argument);
  EXPECT_THROW(blobs.Path(std::string(64, 'Z')), std::invalid_argument);
}

TEST(BlobStoreTest, CorruptionDetectedAndRepairedByPut) {
  testing::TempDir dir;
  BlobStore blobs(dir.path());
  std::string bytes(4096, 'x');
  std::string sha = blobs.Put(bytes);
  // Flip one byte in place.
  {
    fs::permissions(blobs.Path(sha), fs::perms::owner_write, fs::perm_options::add);
    std::fstream f(blobs.Path(sha), std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(100);
    f.put('y');
  }
  EXPECT_TRUE(blobs.Has(sha));
  EXPECT_FALSE(blobs.Verify(sha));
  // A truncated blob is replaced by the next Put of the same bytes.
  fs::resize_file(blobs.Path(sha), 10);
  EXPECT_FALSE(blobs.Verify(sha));
  EXPECT_EQ(blobs.Put(bytes), sha);
  EXPECT_TRUE(blobs.Verify(sha));
}

TEST(BlobBatchTest, BlobsAppearWholeOnlyAtCommit) {
  testing::TempDir dir;
  BlobStore blobs(dir.path() / "blobs");
  const std::string old_sha = blobs.Put(std::string_view("stored before"));
  BlobBatch batch(blobs);
  std::vector<std::string> shas;
  for (int i = 0; i < 20; ++i) shas.push_back(batch.Add("frame " + std::to_string(i)));
  EXPECT_EQ(batch.Add(std::string_view("frame 3")), shas[3]);  // added twice, written once
  EXPECT_EQ(batch.Add(std::string_view("stored before")), old_sha);
  for (const std::string& sha : shas) EXPECT_FALSE(blobs.Has(sha)) << "visible before Commit";
  ASSERT_EQ(batch.written().size(), 20u);
  EXPECT_EQ(batch.written().count(old_sha), 0u);
  EXPECT_EQ(batch.written().at(shas[12]), std::string("frame 12").size());
  batch.Commit();
  for (int i = 0; i < 20; ++i) {
    const std::vector<std::uint8_t> got = blobs.Get(shas[static_cast<std::size_t>(i)]);
    EXPECT_EQ(std::string(got.begin(), got.end()), "frame " + std::to_string(i));
  }
  EXPECT_TRUE(fs::is_empty(dir.path() / "blobs" / "tmp"));
  EXPECT_THROW(batch.Add(std::string_view("late")), std::logic_error);
}

TEST(BlobBatchTest, WithoutCommitNothingIsStoredAndNoTempFileStays) {
  testing::TempDir dir;
  BlobStore blobs(dir.path() / "blobs");
  std::string sha;
  {
    BlobBatch batch(blobs);
    sha = batch.Add(std::string_view("abandoned"));
    EXPECT_FALSE(fs::is_empty(dir.path() / "blobs" / "tmp"));
  }
  EXPECT_FALSE(blobs.Has(sha));
  EXPECT_TRUE(fs::is_empty(dir.path() / "blobs" / "tmp"));
}

TEST(BlobBatchTest, ReplacesADamagedBlobOfTheWrongSize) {
  testing::TempDir dir;
  BlobStore blobs(dir.path() / "blobs");
  const std::string bytes = "the real bytes";
  const std::string sha = blobs.Put(bytes);
  std::ofstream(blobs.Path(sha), std::ios::trunc) << "torn";
  BlobBatch batch(blobs);
  EXPECT_EQ(batch.Add(bytes), sha);
  EXPECT_TRUE(batch.written().empty());  // a repair, not a new blob: never to be removed again
  batch.Commit();
  EXPECT_TRUE(blobs.Verify(sha));
}

TEST(BlobStoreTest, RemoveDeletes) {
  testing::TempDir dir;
  BlobStore blobs(dir.path());
  std::string sha = blobs.Put(std::string_view("gone soon"));
  EXPECT_TRUE(blobs.Remove(sha));
  EXPECT_FALSE(blobs.Has(sha));
}

TEST(BlobStoreTest, ConcurrentPutsOfSameAndDifferentBytes) {
  testing::TempDir dir;
  BlobStore blobs(dir.path());
  std::vector<std::thread> threads;
  std::vector<std::string> shas(8);
  for (int t = 0; t < 8; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 50; ++i) {
        blobs.Put("shared payload " + std::to_string(i));
      }
      shas[static_cast<std::size_t>(t)] = blobs.Put("own " + std::to_string(t));
    });
  }
  for (auto& th : threads) th.join();
  for (int i = 0; i < 50; ++i) {
    EXPECT_TRUE(blobs.Verify(Sha256Hex("shared payload " + std::to_string(i))));
  }
  for (const auto& sha : shas) EXPECT_TRUE(blobs.Verify(sha));
  EXPECT_TRUE(fs::is_empty(dir.path() / "tmp"));
}

}  // namespace
}  // namespace erz::storage
