// Per-STATE estimators of the driver: velocity observer, STATE sequence tracking, board-clock
// mapping. Fixed-size state, no allocation after construction: they run on the 1 kHz path.
// Python equivalents (the tests' oracles) are in test/driver_oracle.py.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "protocol.hpp"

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
// duplicate, reordered (late, dropped) or resync (a rebooted board: after `resync_after`
// consecutive seqs older than the window the stream restarts at the newest of them).
class SequenceTracker {
 public:
  enum class Kind : uint8_t { New, Duplicate, Reordered, Resync };
  struct Verdict {
    Kind kind;
    int64_t lost;  // New: seqs skipped; Reordered: -1 when a late one fills a counted gap
  };
  explicit SequenceTracker(int window = 1024, int resync_after = 8);
  void reset();
  Verdict classify(uint32_t seq);  // seq != 0
  bool has_newest() const { return has_newest_; }
  uint32_t newest() const { return newest_; }

 private:
  bool seen(uint32_t seq) const;
  void remember(uint32_t seq);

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
class ClockMapper {
 public:
  ClockMapper(double window_s = 1.0, bool fixed = false, int capacity = 16384);
  void reset();
  bool anchored() const { return count_ > 0; }
  int64_t offset_ns() const { return count_ > 0 ? candidates_[head_].offset : 0; }
  int64_t map(uint64_t tick_us, int64_t receive_ns);
  uint64_t restarts() const { return restarts_; }

 private:
  struct Candidate {
    int64_t tick_us;
    int64_t offset;
  };
  int64_t window_us_;
  bool fixed_;
  std::vector<Candidate> candidates_;  // ring, offsets increasing from head_
  int head_ = 0;
  int count_ = 0;
  bool has_last_ = false;
  int64_t last_tick_ = 0;
  int64_t last_stamp_ = 0;
  uint64_t restarts_ = 0;
};

}  // namespace arash::driver
