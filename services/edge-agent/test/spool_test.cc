// Tests of the durable episode spool: chunking, acks, status, and recovery after kill -9 and torn
// writes.
#include "edge/spool.h"

#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>

#include <gtest/gtest.h>

namespace erz::edge {
namespace {

namespace fs = std::filesystem;

class SpoolTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("erz_spool_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
  }
  void TearDown() override { fs::remove_all(dir_); }

  // All sample records of an episode, from its pending chunks in order.
  std::vector<Record> Samples(const Spool& spool, const std::string& episode) {
    std::vector<Record> out;
    for (const auto& c : spool.Pending()) {
      if (c.episode_id != episode) continue;
      for (auto& r : ParseChunk(spool.ReadChunk(c))) {
        if (r.type != RecordType::kChunkHeader && r.type != RecordType::kEpisodeEnd) out.push_back(r);
      }
    }
    return out;
  }

  fs::path dir_;
};

TEST_F(SpoolTest, EpisodeIsCutIntoBoundedChunksAndReadsBackInOrder) {
  SpoolOptions o;
  o.max_chunk_bytes = 64 * 1024;
  Spool spool(dir_, o);
  spool.BeginEpisode("ep-1", {{"robot_id", "rover-0"}});
  const std::string frame(10'000, 'x');
  for (int i = 0; i < 30; ++i) spool.Append(RecordType::kFrame, 100.0 + i, frame + std::to_string(i));
  spool.EndEpisode({{"reason", "done"}});

  const auto pending = spool.Pending();
  ASSERT_GE(pending.size(), 5u);
  for (std::size_t i = 0; i < pending.size(); ++i) {
    EXPECT_EQ(pending[i].seq, i);
    EXPECT_LE(pending[i].size_bytes, o.max_chunk_bytes);
    EXPECT_EQ(pending[i].last, i + 1 == pending.size());
    const auto records = ParseChunk(spool.ReadChunk(pending[i]));
    const auto header = nlohmann::json::parse(records.front().payload);
    EXPECT_EQ(header.at("episode_id"), "ep-1");
    EXPECT_EQ(header.at("seq"), i);
    EXPECT_EQ(header.contains("meta"), i == 0);
  }
  const auto samples = Samples(spool, "ep-1");
  ASSERT_EQ(samples.size(), 30u);
  for (int i = 0; i < 30; ++i) {
    EXPECT_EQ(samples[i].t_unix_s, 100.0 + i);
    EXPECT_EQ(samples[i].payload, frame + std::to_string(i));
  }
  const auto last = ParseChunk(spool.ReadChunk(pending.back()));
  EXPECT_EQ(last.back().type, RecordType::kEpisodeEnd);
}

TEST_F(SpoolTest, AckDeletesOnlyThatChunkAndDuplicateAcksAreHarmless) {
  Spool spool(dir_, SpoolOptions{4096, true});
  spool.BeginEpisode("ep-2");
  for (int i = 0; i < 20; ++i) spool.Append(RecordType::kTelemetry, i, std::string(500, 'a'));
  spool.EndEpisode();
  const auto before = spool.Pending();
  ASSERT_GE(before.size(), 3u);
  EXPECT_TRUE(spool.Ack("ep-2", 1));
  EXPECT_FALSE(spool.Ack("ep-2", 1));
  EXPECT_FALSE(spool.Ack("ep-9", 0));
  EXPECT_FALSE(spool.Ack("../etc", 0));
  const auto after = spool.Pending();
  EXPECT_EQ(after.size(), before.size() - 1);
  for (const auto& c : after) EXPECT_NE(c.seq, 1u);
  EXPECT_EQ(spool.Status().chunks_pending, static_cast<int64_t>(after.size()));
}

TEST_F(SpoolTest, StatusCountsEpisodesSamplesAndPendingChunksAcrossProcesses) {
  {
    Spool spool(dir_);
    spool.BeginEpisode("a");
    for (int i = 0; i < 7; ++i) spool.Append(RecordType::kControl, i, "{}");
    spool.EndEpisode();
    spool.BeginEpisode("b");
    for (int i = 0; i < 5; ++i) spool.Append(RecordType::kControl, i, "{}");
    for (int i = 0; i < 3; ++i) spool.Append(RecordType::kFrame, i, "jpeg");
    spool.Append(RecordType::kTelemetry, 9, "{}");
    // Another process reads the status while "b" is still being recorded.
    const SpoolStatus live = Spool::ReadStatus(dir_);
    EXPECT_EQ(live.episodes_recorded, 2);
    EXPECT_EQ(live.samples_recorded, 13);  // control and telemetry; frames apart
    EXPECT_EQ(live.frames_recorded, 3);
    EXPECT_EQ(live.chunks_pending, 1);
    EXPECT_EQ(live.open_episode, "b");
    spool.EndEpisode();
  }
  const SpoolStatus s = Spool::ReadStatus(dir_);
  EXPECT_EQ(s.episodes_recorded, 2);
  EXPECT_EQ(s.samples_recorded, 13);
  EXPECT_EQ(s.frames_recorded, 3);
  EXPECT_EQ(s.chunks_pending, 2);
  EXPECT_EQ(s.open_episode, "");
  const auto j = s.ToJson();
  for (const char* key :
       {"episodes_recorded", "samples_recorded", "frames_recorded", "chunks_pending"}) {
    EXPECT_TRUE(j.at(key).is_number_integer()) << key;
  }
}

TEST_F(SpoolTest, BadInputIsRefusedWithoutTouchingWhatIsStored) {
  Spool spool(dir_, SpoolOptions{8192, true});
  EXPECT_THROW(spool.Append(RecordType::kControl, 0, "x"), std::logic_error);
  EXPECT_THROW(spool.BeginEpisode(""), std::invalid_argument);
  EXPECT_THROW(spool.BeginEpisode("a/b"), std::invalid_argument);
  EXPECT_THROW(spool.BeginEpisode("a.b"), std::invalid_argument);
  spool.BeginEpisode("ok");
  EXPECT_THROW(spool.BeginEpisode("other"), std::logic_error);
  spool.Append(RecordType::kControl, 1, "kept");
  EXPECT_THROW(spool.Append(RecordType::kFrame, 2, std::string(9000, 'x')), std::invalid_argument);
  EXPECT_THROW(spool.Append(RecordType::kEpisodeEnd, 2, "{}"), std::invalid_argument);
  spool.EndEpisode();
  EXPECT_THROW(spool.BeginEpisode("ok"), std::invalid_argument);  // ids are never reused
  const auto samples = Samples(spool, "ok");
  ASSERT_EQ(samples.size(), 1u);
  EXPECT_EQ(samples[0].payload, "kept");
}

TEST_F(SpoolTest, KillNineMidEpisodeLosesNothingThatWasAppended) {
  int pipe_fd[2];
  ASSERT_EQ(::pipe(pipe_fd), 0);
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    ::close(pipe_fd[0]);
    Spool spool(dir_, SpoolOptions{16 * 1024, true});
    spool.BeginEpisode("crash", {{"robot_id", "rover-3"}});
    for (int i = 0;; ++i) {
      spool.Append(RecordType::kTelemetry, i, "sample-" + std::to_string(i) + std::string(300, 'p'));
      // Tell the parent that sample i is durable; it kills us at some point while we write.
      if (::write(pipe_fd[1], &i, sizeof i) != sizeof i) ::_exit(3);
    }
  }
  ::close(pipe_fd[1]);
  int last_done = -1, got = 0;
  while (got < 150 && ::read(pipe_fd[0], &last_done, sizeof last_done) == sizeof last_done) ++got;
  ::kill(child, SIGKILL);
  // Drain what the child reported before it died.
  int v = 0;
  while (::read(pipe_fd[0], &v, sizeof v) == sizeof v) last_done = v;
  ::close(pipe_fd[0]);
  int status = 0;
  ::waitpid(child, &status, 0);
  ASSERT_TRUE(WIFSIGNALED(status));
  ASSERT_GE(last_done, 149);

  Spool recovered(dir_, SpoolOptions{16 * 1024, true});
  EXPECT_EQ(recovered.open_episode(), "");  // closed as interrupted
  const auto samples = Samples(recovered, "crash");
  ASSERT_GE(static_cast<int>(samples.size()), last_done + 1);
  for (int i = 0; i <= last_done; ++i) {
    EXPECT_EQ(samples[static_cast<std::size_t>(i)].payload.rfind("sample-" + std::to_string(i) + "p", 0), 0u) << i;
  }
  const auto pending = recovered.Pending();
  ASSERT_FALSE(pending.empty());
  EXPECT_TRUE(pending.back().last);
  const auto end = ParseChunk(recovered.ReadChunk(pending.back())).back();
  ASSERT_EQ(end.type, RecordType::kEpisodeEnd);
  EXPECT_TRUE(nlohmann::json::parse(end.payload).at("interrupted").get<bool>());
  EXPECT_EQ(recovered.Status().samples_recorded, static_cast<int64_t>(samples.size()));
  // The spool goes on recording after recovery.
  recovered.BeginEpisode("after");
  recovered.Append(RecordType::kControl, 1, "x");
  recovered.EndEpisode();
  EXPECT_EQ(Samples(recovered, "after").size(), 1u);
}

TEST_F(SpoolTest, TornTailIsCutAtTheLastWholeRecord) {
  {
    Spool spool(dir_);
    spool.BeginEpisode("torn");
    for (int i = 0; i < 3; ++i) spool.Append(RecordType::kControl, i, "r" + std::to_string(i));
  }
  // The destructor does not seal (a crash would not either); add a torn partial record.
  fs::path part;
  for (const auto& e : fs::directory_iterator(dir_ / "open")) part = e.path();
  ASSERT_FALSE(part.empty());
  {
    std::ofstream out(part, std::ios::binary | std::ios::app);
    const char garbage[] = {0x40, 0, 0, 0, 0x11, 0x22, 0x33, 0x44, 0x0a, 'h', 'a'};
    out.write(garbage, sizeof garbage);
  }
  Spool recovered(dir_);
  const auto samples = Samples(recovered, "torn");
  ASSERT_EQ(samples.size(), 3u);
  EXPECT_EQ(samples[2].payload, "r2");
  for (const auto& c : recovered.Pending()) EXPECT_NO_THROW(ParseChunk(recovered.ReadChunk(c)));
}

// A file size limit (RLIMIT_FSIZE) makes a write stop part way and then fail, as a full disk does
// (EFBIG instead of ENOSPC; SIGXFSZ ignored), without the root a small mount would need.
class FileSizeLimit {
 public:
  explicit FileSizeLimit(rlim_t bytes) : old_handler_(::signal(SIGXFSZ, SIG_IGN)) {
    ::getrlimit(RLIMIT_FSIZE, &old_);
    rlimit limit = old_;
    limit.rlim_cur = bytes;
    EXPECT_EQ(::setrlimit(RLIMIT_FSIZE, &limit), 0);
  }
  ~FileSizeLimit() {
    ::setrlimit(RLIMIT_FSIZE, &old_);
    ::signal(SIGXFSZ, old_handler_);
  }
  FileSizeLimit(const FileSizeLimit&) = delete;
  FileSizeLimit& operator=(const FileSizeLimit&) = delete;

 private:
  rlimit old_{};
  sighandler_t old_handler_;
};

std::uintmax_t OpenPartBytes(const fs::path& dir) {
  for (const auto& e : fs::directory_iterator(dir / "open")) return fs::file_size(e.path());
  return 0;
}

TEST_F(SpoolTest, DiskFullRefusesTheWriteKeepsWholeRecordsAndGoesOnWhenSpaceReturns) {
  SpoolOptions o;
  o.max_chunk_bytes = 8 * 1024;  // the 1 kB records below rotate parts every few appends
  Spool spool(dir_, o);
  {
    FileSizeLimit full(10);  // not even the episode's header fits
    EXPECT_THROW(spool.BeginEpisode("ep-full", {{"robot_id", "rover-0"}}), std::runtime_error);
  }
  // Not begun, and nothing of it left to block the next one.
  EXPECT_EQ(spool.open_episode(), "");
  EXPECT_TRUE(fs::is_empty(dir_ / "open"));
  EXPECT_EQ(spool.Status().episodes_recorded, 0);

  spool.BeginEpisode("ep-1", {{"robot_id", "rover-0"}});
  const std::string record(1000, 'r');
  std::vector<double> appended;
  for (int i = 0; i < 40; ++i) {
    if (i % 3 == 1) {
      // Room for part of the record only; when it starts a new part (the chunk is full), room
      // for that part's header and part of the record.
      const bool rotates = OpenPartBytes(dir_) + record.size() + 100 > o.max_chunk_bytes;
      FileSizeLimit full(rotates ? 150 : OpenPartBytes(dir_) + 100);
      EXPECT_THROW(spool.Append(RecordType::kFrame, i, record), std::runtime_error) << i;
    } else {
      spool.Append(RecordType::kFrame, i, record);
      appended.push_back(i);
    }
  }
  {
    FileSizeLimit full(1);
    EXPECT_THROW(spool.EndEpisode({{"reason", "done"}}), std::runtime_error);
  }
  EXPECT_EQ(spool.open_episode(), "ep-1");
  spool.EndEpisode({{"reason", "done"}});
  EXPECT_EQ(spool.open_episode(), "");

  // Every chunk parses; every appended record is there once, in order; none of the refused.
  std::vector<double> stored;
  for (const Record& r : Samples(spool, "ep-1")) stored.push_back(r.t_unix_s);
  EXPECT_EQ(stored, appended);
  const auto pending = spool.Pending();
  ASSERT_GE(pending.size(), 3u);
  for (std::size_t i = 0; i < pending.size(); ++i) {
    EXPECT_EQ(pending[i].seq, i);
    EXPECT_EQ(pending[i].last, i + 1 == pending.size());
  }
  const SpoolStatus status = Spool::ReadStatus(dir_);
  EXPECT_EQ(status.episodes_recorded, 1);
  EXPECT_EQ(status.frames_recorded, static_cast<int64_t>(appended.size()));
  EXPECT_EQ(status.chunks_pending, static_cast<int64_t>(pending.size()));
  spool.BeginEpisode("ep-2");
  EXPECT_EQ(spool.open_episode(), "ep-2");
}

TEST(SpoolChunk, CorruptChunkBytesAreRejected) {
  EXPECT_THROW(ParseChunk("not a chunk"), std::runtime_error);
  EXPECT_THROW(ParseChunk(""), std::runtime_error);
}

}  // namespace
}  // namespace erz::edge
