// Tests for the large-body parts of common/http.h: prefix routes, per-route body limits, bodies
// streamed to a file, file responses (sendfile) with ranges and conditional requests.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

#include "common/http.h"
#include "net_test_support.h"

namespace erz::http {
namespace {

namespace fs = std::filesystem;

using test_support::TempDir;

std::string Pattern(std::size_t n) { return test_support::Pattern(n, 7); }

std::string ReadAll(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::string Url(const Server& s) { return "http://127.0.0.1:" + std::to_string(s.port()); }

TEST(HttpRange, ParsesTheSingleRangeForms) {
  auto r = ParseRange("bytes=0-9", 100);
  EXPECT_EQ(r.kind, RangeRequest::kPartial);
  EXPECT_EQ(r.offset, 0u);
  EXPECT_EQ(r.length, 10u);
  r = ParseRange("bytes=90-", 100);
  EXPECT_EQ(r.kind, RangeRequest::kPartial);
  EXPECT_EQ(r.offset, 90u);
  EXPECT_EQ(r.length, 10u);
  r = ParseRange("bytes=-30", 100);
  EXPECT_EQ(r.kind, RangeRequest::kPartial);
  EXPECT_EQ(r.offset, 70u);
  EXPECT_EQ(r.length, 30u);
  r = ParseRange("bytes=-300", 100);  // a suffix longer than the file: all of it
  EXPECT_EQ(r.offset, 0u);
  EXPECT_EQ(r.length, 100u);
  r = ParseRange("bytes=50-1000", 100);  // last position clamped
  EXPECT_EQ(r.length, 50u);
  EXPECT_EQ(ParseRange("bytes=100-", 100).kind, RangeRequest::kUnsatisfiable);
  EXPECT_EQ(ParseRange("bytes=-0", 100).kind, RangeRequest::kUnsatisfiable);
  EXPECT_EQ(ParseRange("bytes=0-", 0).kind, RangeRequest::kUnsatisfiable);
  // Ignored: no header, another unit, bad syntax, last < first, several ranges.
  for (const char* ignored : {"", "items=0-1", "bytes=a-b", "bytes=5-2", "bytes=0-1,4-5",
                              "bytes=", "bytes=1", "bytes=--1", "bytes=99999999999999999999-"}) {
    EXPECT_EQ(ParseRange(ignored, 100).kind, RangeRequest::kFull) << ignored;
  }
}

TEST(HttpRange, EtagListMatching) {
  EXPECT_TRUE(EtagListMatches("\"abc\"", "\"abc\""));
  EXPECT_TRUE(EtagListMatches("\"x\", W/\"abc\"", "\"abc\""));
  EXPECT_TRUE(EtagListMatches("*", "\"abc\""));
  EXPECT_FALSE(EtagListMatches("\"abd\"", "\"abc\""));
  EXPECT_FALSE(EtagListMatches("abc", "\"abc\""));
}

class StreamServerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    data_ = Pattern(3 << 20);  // larger than the socket buffers, so sendfile has to wait
    file_ = dir_.path() / "blob.bin";
    std::ofstream(file_, std::ios::binary) << data_;
  }

  TempDir dir_{"erz_http_stream_"};
  std::string data_;
  fs::path file_;
  EventLoop loop_{2};
};

TEST_F(StreamServerTest, PrefixRoutesAndTheLongestPrefixWins) {
  Server server(loop_, {});
  server.RoutePrefix("GET", "/a/", [](const Request& r) { return Response::Bytes(r.path, "t"); });
  server.RoutePrefix("PUT", "/a/b/", [](const Request&) { return Response::Bytes("ab", "t"); });
  server.Route("GET", "/a/exact", [](const Request&) { return Response::Bytes("exact", "t"); });
  server.Start();
  Client c(Url(server));
  EXPECT_EQ(c.Get("/a/x/y?q=1").body, "/a/x/y");
  EXPECT_EQ(c.Get("/a/exact").body, "exact");
  EXPECT_EQ(c.Send("PUT", "/a/b/c", "", "").body, "ab");
  EXPECT_EQ(c.Get("/a/b/c").status, 405);  // the longest prefix has no GET
  EXPECT_EQ(c.Get("/b").status, 404);
}

TEST_F(StreamServerTest, StreamsALargeBodyToAFileUnderTheRoutesLimit) {
  Server server(loop_, {});  // 1 MiB default limit
  fs::path kept;
  std::string seen_body;
  server.Route(
      "PUT", "/up",
      [&](const Request& r) {
        seen_body = r.body;
        kept = dir_.path() / "kept.bin";
        fs::rename(r.body_file, kept);
        return Response::MakeJson({{"ok", true}});
      },
      RouteOptions{.max_body_bytes = 4 << 20, .body_dir = dir_.path() / "bodies"});
  server.Route(
      "PUT", "/discard",
      [&](const Request&) {
        return Response::MakeJson({{"ok", true}});
      },
      RouteOptions{.max_body_bytes = 4 << 20, .body_dir = dir_.path() / "bodies"});
  server.Start();
  Client c(Url(server));
  EXPECT_EQ(c.SendFile("PUT", "/up", file_, "application/octet-stream").status, 200);
  EXPECT_TRUE(seen_body.empty());
  EXPECT_EQ(ReadAll(kept), data_);
  EXPECT_EQ(c.SendFile("PUT", "/discard", file_, "application/octet-stream").status, 200);
  EXPECT_TRUE(fs::is_empty(dir_.path() / "bodies"));  // the server removed the unkept body
  // Beyond the route's limit: 413 from the Content-Length alone.
  const std::string big(5 << 20, 'x');
  Client c2(Url(server));
  EXPECT_EQ(c2.Send("PUT", "/up", big, "application/octet-stream").status, 413);
  // A route without its own limit keeps the server's.
  Client c3(Url(server));
  EXPECT_EQ(c3.Send("PUT", "/nope", std::string(2 << 20, 'x'), "t").status, 413);
}

TEST_F(StreamServerTest, OnHeaderRefusesBeforeTheBody) {
  Server server(loop_, {});
  bool handler_ran = false;
  server.Route(
      "PUT", "/up",
      [&](const Request&) {
        handler_ran = true;
        return Response::MakeJson({});
      },
      RouteOptions{.max_body_bytes = 4 << 20,
                   .body_dir = dir_.path() / "bodies",
                   .on_header = [](const Request& r) -> std::optional<Response> {
                     if (r.Header("authorization") != "Bearer ok") {
                       return Response::Error(401, "no");
                     }
                     return std::nullopt;
                   }});
  server.Start();
  Client bad(Url(server));
  EXPECT_EQ(bad.SendFile("PUT", "/up", file_, "application/octet-stream").status, 401);
  EXPECT_FALSE(handler_ran);
  Client good(Url(server));
  EXPECT_EQ(good.SendFile("PUT", "/up", file_, "application/octet-stream",
                          {{"Authorization", "Bearer ok"}})
                .status,
            200);
  EXPECT_TRUE(handler_ran);
}

TEST_F(StreamServerTest, ServesFilesWithRangesAndConditions) {
  Server server(loop_, {});
  const std::string etag = "\"v1\"";
  const auto serve = [&](const Request& r) { return ServeFile(r, file_, etag); };
  server.Route("GET", "/f", serve);
  server.Route("HEAD", "/f", serve);
  server.Start();
  ClientOptions big;
  big.max_body_bytes = 8 << 20;
  Client c(Url(server), big);
  ClientResponse r = c.Get("/f");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.body, data_);
  EXPECT_EQ(r.headers["etag"], etag);
  EXPECT_EQ(r.headers["accept-ranges"], "bytes");

  r = c.Get("/f", {{"Range", "bytes=1000-1999"}});
  EXPECT_EQ(r.status, 206);
  EXPECT_EQ(r.body, data_.substr(1000, 1000));
  EXPECT_EQ(r.headers["content-range"], "bytes 1000-1999/" + std::to_string(data_.size()));

  r = c.Get("/f", {{"Range", "bytes=-10"}});
  EXPECT_EQ(r.status, 206);
  EXPECT_EQ(r.body, data_.substr(data_.size() - 10));

  r = c.Get("/f", {{"Range", "bytes=" + std::to_string(data_.size()) + "-"}});
  EXPECT_EQ(r.status, 416);
  EXPECT_EQ(r.headers["content-range"], "bytes */" + std::to_string(data_.size()));

  r = c.Get("/f", {{"If-None-Match", etag}});
  EXPECT_EQ(r.status, 304);
  EXPECT_TRUE(r.body.empty());

  r = c.Get("/f", {{"Range", "bytes=0-9"}, {"If-Range", etag}});
  EXPECT_EQ(r.status, 206);
  r = c.Get("/f", {{"Range", "bytes=0-9"}, {"If-Range", "\"old\""}});
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.body.size(), data_.size());

  r = c.Send("HEAD", "/f", "", "");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers["content-length"], std::to_string(data_.size()));
  EXPECT_TRUE(r.body.empty());
  // The connection is still usable after all of these (keep-alive).
  EXPECT_EQ(c.Get("/f", {{"Range", "bytes=5-5"}}).body, data_.substr(5, 1));
  EXPECT_EQ(server.connections_accepted(), 1u);
}

TEST_F(StreamServerTest, AMissingFileAnswers500) {
  Server server(loop_, {});
  server.Route("GET", "/f", [&](const Request&) {
    return Response::File(dir_.path() / "missing", 0, 10, "application/octet-stream");
  });
  server.Start();
  Client c(Url(server));
  EXPECT_EQ(c.Get("/f").status, 500);
  EXPECT_EQ(c.Get("/f").status, 500);  // and the connection lives on
}

}  // namespace
}  // namespace erz::http
