// Per-STATE estimators of the driver: velocity observer, STATE sequence tracking, board-clock
// mapping. Fixed-size state, no allocation after construction: they run on the 1 kHz path.
// Python equivalents (the tests' oracles) are in test/driver_oracle.py.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "protocol/protocol.hpp"

namespace arash::driver {

// 2nd-order tracking observer (alpha-beta filter) per axis on floor-quantised positions; poles
// at exp(s dt) of s^2 + 2 zeta w s + w^2, gains recomputed for the actual step (a lost sample is
// a longer step; a long gap tends to the mean velocity over it).
class VelocityFilter {
 public:
  VelocityFilter() = default;
  VelocityFilter(const double frequency_hz[3], double damping, double nominal_period);

  // (alpha, beta) of one axis for a step of dt seconds.
  void gains(int axis, double dt, double& alpha, double& beta) const;
  void reset() { initialised_ = false; }
  bool initialised() const { return initialised_; }
  // Feed one position taken dt after the previous one; writes the velocity. The first sample
  // starts the filter at rest. dt must be finite and > 0 (the caller guarantees it).
  void update(const double position[3], double dt, double velocity[3]);

 private:
  double omega_[3] = {0, 0, 0};
  double damping_ = 1.0;
  double nominal_period_ = 0.001;
  double nominal_alpha_[3] = {0, 0, 0};
  double nominal_beta_per_dt_[3] = {0, 0, 0};
  double x_[3] = {0, 0, 0};
  double v_[3] = {0, 0, 0};
  bool initialised_ = false;
};

// Classifies STATE seqs (mod 2^32) as new (a measurement; skipped seqs counted lost),
// duplicate, reordered (late, dropped), jump (more than the window ahead: dropped, nothing
// counted lost) or resync (a rebooted board, or one whose seq jumped: after `resync_after`
// consecutive seqs outside the window, behind it or ahead of it, the stream restarts at the
// newest of them). So a new STATE counts at most window - 1 lost: a CRC-valid STATE whose seq
// jumped by 2^31 - 1 is one dropped STATE, not 2^31 - 2 lost ones (docs/driver.md).
class SequenceTracker {
 public:
  enum class Kind : uint8_t { New, Duplicate, Reordered, Resync, Jump };
  struct Verdict {
    Kind kind;
    int64_t lost;  // New: seqs skipped; Reordered: -1 when a late one fills a counted gap
  };
  explicit SequenceTracker(int window = 1024, int resync_after = 8);
  void reset();
  int window() const { return window_; }
  int resync_after() const { return resync_after_; }
  Verdict classify(uint32_t seq);  // seq != 0
  bool has_newest() const { return has_newest_; }
  uint32_t newest() const { return newest_; }

 private:
  bool seen(uint32_t seq) const;
  void remember(uint32_t seq);
  void start_at(uint32_t seq);  // the stream's first seq, or the one it restarts at
  // A seq outside the window (ahead of it or behind it): the `resync_after`-th in a row
  // restarts the stream there (Resync), any before it is dropped as `otherwise`.
  Verdict outside_window(uint32_t seq, Kind otherwise);

  int window_;
  int resync_after_;
  // By slot seq & (size - 1) the seq last remembered there (0 = empty). The size is a power of
  // two >= window + 2: the seqs within the window (window + 2 values across a wrap, 0 skipped)
  // each have their own slot, so seen() is exact there.
  std::vector<uint32_t> remembered_;
  bool has_newest_ = false;
  uint32_t newest_ = 0;
  uint32_t first_ = 0;
  int out_of_window_ = 0;
};

// Board tick_us -> ROS time [ns]: stamp = tick_us * 1000 + offset, offset = min over a sliding
// window of board time of (receive time - tick time): the least-delayed sample sets it, so
// jitter (which only adds delay) does not enter, and drift is followed as the window slides.
// Stamps are strictly increasing; a tick going backwards restarts the mapping. fixed=true
// (lock-step): the first sample's offset is kept.
//
// At the extremes (docs/driver.md, "Clock mapping"): tick_us is unsigned and every difference is
// taken between ticks (never tick_us * 1000 itself, which overflows past 2^63 ns): a candidate is
// kept as (tick, receive time), and stamp = receive(head) + (tick - tick(head)) * 1000 with the
// head at most a window behind. So 2^63 or 2^64-1 is a tick like any other, the wrap 2^64-1 -> 0
// goes back (a restart), and a jump forward gives the new sample's receive time (a new minimum
// offset). A stamp that does not fit int64 (fixed mode after a jump of centuries, a receive time
// near the end of int64) restarts the mapping at that sample; the +1 ns of strictness saturates.
class ClockMapper {
 public:
  ClockMapper(double window_s = 1.0, bool fixed = false, int capacity = 16384);
  void reset();
  bool anchored() const { return count_ > 0; }
  // The offset in use, receive - tick * 1000 [ns] (saturated to int64; for the log).
  int64_t offset_ns() const;
  int64_t map(uint64_t tick_us, int64_t receive_ns);
  uint64_t restarts() const { return restarts_; }

 private:
  struct Candidate {
    uint64_t tick_us;
    int64_t receive_ns;
  };
  // (receive - tick * 1000) of a minus that of b, exactly.
  static __int128 offset_difference(const Candidate& a, const Candidate& b);
  void restart();

  uint64_t window_us_;
  bool fixed_;
  std::vector<Candidate> candidates_;  // ring, offsets increasing from head_
  int head_ = 0;
  int count_ = 0;
  bool has_last_ = false;
  uint64_t last_tick_ = 0;
  int64_t last_stamp_ = 0;
  uint64_t restarts_ = 0;
};

}  // namespace arash::driver
