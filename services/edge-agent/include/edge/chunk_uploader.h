// Which of the spool's sealed chunks the agent sends to ingest, and when: the bookkeeping of the
// agent's upload thread without its I/O. No DDS, no spool, no clock of its own (every call takes
// `now_s`, steady seconds), single-threaded: the upload thread owns it.
//
// A chunk is in flight from Sent() until its ack or until ack_timeout_s pass (then it is due
// again: an ack may be lost). An accepted (or duplicate) ack forgets it: the caller deletes it
// from the spool. A rejection keeps it and backs off, doubling from retry_backoff_s up to
// max_backoff_s, before it is due again. At most max_chunks_in_flight are in flight. While no
// ingest listens, nothing is due and what was in flight is sent again once one does.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "edge/spool.h"

namespace erz::edge {

struct UploaderOptions {
  double ack_timeout_s = 10;
  double retry_backoff_s = 1;
  double max_backoff_s = 60;
  int max_chunks_in_flight = 4;
};

class ChunkUploader {
 public:
  // Throws std::invalid_argument naming an option that is not positive (or a max_backoff_s
  // below retry_backoff_s).
  explicit ChunkUploader(UploaderOptions options);

  struct Due {
    SealedChunk chunk;
    bool resend = false;  // it was sent before and its ack did not come in time
  };
  // The chunks to send now, oldest first, from `pending` (the spool's sealed chunks, oldest
  // first): not in flight, not backing off, and no more than the in-flight limit allows.
  // Chunks no longer pending are forgotten.
  std::vector<Due> DueNow(const std::vector<SealedChunk>& pending, bool ingest_listens,
                          double now_s);
  // The caller has written the chunk (call it only then: one that could not be written stays
  // due).
  void Sent(const SealedChunk& chunk, double now_s);
  // Ingest's answer for (episode, seq). accepted: true for accepted and duplicate. Returns the
  // backoff before the next try of a rejected chunk (0 for an accepted one).
  double OnAck(const std::string& episode_id, std::uint32_t seq, bool accepted, double now_s);
  // Seconds from the chunk's first send to now_s (its upload time when asked at its ack, resends
  // and backoffs included); nullopt for a chunk not sent since it was last forgotten.
  std::optional<double> UploadSeconds(const std::string& episode_id, std::uint32_t seq,
                                      double now_s) const;

  int in_flight(double now_s) const;  // chunks sent and neither acked nor timed out

 private:
  struct Tracked {
    double sent_s = -1;        // when last sent; < 0: not in flight
    double first_sent_s = -1;  // when first sent; < 0: never
    double retry_at_s = 0;
    double backoff_s = 0;
  };
  bool InFlight(const Tracked& t, double now_s) const;

  UploaderOptions options_;
  std::map<std::pair<std::string, std::uint32_t>, Tracked> tracked_;
};

}  // namespace erz::edge
