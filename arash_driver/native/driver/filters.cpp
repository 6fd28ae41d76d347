#include "driver/filters.hpp"

#include <algorithm>
#include <climits>
#include <cstdint>

namespace arash::driver {

// ---------------------------------------------------------------- velocity filter
VelocityFilter::VelocityFilter(const double frequency_hz[3], double damping, double nominal_period)
    : damping_(damping), nominal_period_(nominal_period) {
  constexpr double kTwoPi = 6.283185307179586;
  for (int i = 0; i < 3; ++i) {
    omega_[i] = kTwoPi * frequency_hz[i];
    double alpha = 0, beta = 0;
    gains(i, nominal_period, alpha, beta);
    nominal_alpha_[i] = alpha;
    nominal_beta_per_dt_[i] = beta / nominal_period;
  }
}

void VelocityFilter::gains(int axis, double dt, double& alpha, double& beta) const {
  const double w = omega_[axis];
  const double zeta = damping_;
  double product, total;
  if (zeta >= 1.0) {
    const double root = std::sqrt(zeta * zeta - 1.0);
    const double p1 = std::exp((-zeta + root) * w * dt);
    const double p2 = std::exp((-zeta - root) * w * dt);
    product = p1 * p2;
    total = p1 + p2;
  } else {
    const double radius = std::exp(-zeta * w * dt);
    const double angle = std::sqrt(1.0 - zeta * zeta) * w * dt;
    product = radius * radius;
    total = 2.0 * radius * std::cos(angle);
  }
  alpha = 1.0 - product;
  beta = 1.0 + product - total;
}

void VelocityFilter::update(const double position[3], double dt, double velocity[3]) {
  if (!initialised_) {
    for (int i = 0; i < 3; ++i) {
      x_[i] = position[i];
      v_[i] = 0.0;
      velocity[i] = 0.0;
    }
    initialised_ = true;
    return;
  }
  for (int i = 0; i < 3; ++i) {
    double alpha, beta_per_dt;
    if (dt == nominal_period_) {
      alpha = nominal_alpha_[i];
      beta_per_dt = nominal_beta_per_dt_[i];
    } else {
      double beta;
      gains(i, dt, alpha, beta);
      beta_per_dt = beta / dt;
    }
    const double predicted = x_[i] + v_[i] * dt;
    const double error = position[i] - predicted;
    x_[i] = predicted + alpha * error;
    v_[i] = v_[i] + beta_per_dt * error;
    velocity[i] = v_[i];
  }
}

// ---------------------------------------------------------------- sequence tracking
namespace {
size_t slots_for(int window) {  // a power of two >= window + 2
  size_t size = 2;
  while (size < static_cast<size_t>(window) + 2) size <<= 1;
  return size;
}
}  // namespace

SequenceTracker::SequenceTracker(int window, int resync_after)
    : window_(std::max(1, window)),
      resync_after_(std::max(1, resync_after)),
      remembered_(slots_for(std::max(1, window)), 0u) {}

void SequenceTracker::reset() {
  std::fill(remembered_.begin(), remembered_.end(), 0u);
  has_newest_ = false;
  newest_ = first_ = 0;
  out_of_window_ = 0;
}

bool SequenceTracker::seen(uint32_t seq) const { return remembered_[seq & (remembered_.size() - 1)] == seq; }

void SequenceTracker::remember(uint32_t seq) { remembered_[seq & (remembered_.size() - 1)] = seq; }

void SequenceTracker::start_at(uint32_t seq) {
  has_newest_ = true;
  newest_ = first_ = seq;
  remember(seq);
}

SequenceTracker::Verdict SequenceTracker::outside_window(uint32_t seq, Kind otherwise) {
  if (++out_of_window_ < resync_after_) return {otherwise, 0};
  reset();
  start_at(seq);
  return {Kind::Resync, 0};
}

SequenceTracker::Verdict SequenceTracker::classify(uint32_t seq) {
  if (!has_newest_) {
    start_at(seq);
    return {Kind::New, 0};
  }
  const int64_t ahead = protocol::seq_packets_between(seq, newest_);
  if (ahead > 0 && ahead <= window_) {
    out_of_window_ = 0;
    newest_ = seq;
    remember(seq);
    return {Kind::New, ahead - 1};
  }
  if (ahead > window_) return outside_window(seq, Kind::Jump);  // a glitch, or a stream that jumped
  if (-ahead <= window_) {
    out_of_window_ = 0;
    // Seen: by seq, not among the last `window` arrivals (late arrivals pushed seqs still within
    // the window out of that, and a duplicate of one then counted as a late one, taking it off
    // lost: below zero, the unsigned counter wrapped).
    if (seen(seq)) return {Kind::Duplicate, 0};
    remember(seq);
    // A late seq newer than the stream's first one was skipped earlier: it was counted lost.
    const bool filled = protocol::seq_newer(seq, first_);
    return {Kind::Reordered, filled ? -1 : 0};
  }
  return outside_window(seq, Kind::Reordered);  // far behind: a rebooted board, or a glitch
}

// ---------------------------------------------------------------- clock mapping
namespace {
constexpr __int128 kInt64Max = INT64_MAX;
constexpr __int128 kInt64Min = INT64_MIN;
int64_t saturate(__int128 value) {
  return static_cast<int64_t>(value > kInt64Max ? kInt64Max : (value < kInt64Min ? kInt64Min : value));
}
}  // namespace

ClockMapper::ClockMapper(double window_s, bool fixed, int capacity)
    : window_us_(0), fixed_(fixed), candidates_(static_cast<size_t>(std::max(2, capacity))) {
  // Any window from the settings, finite or not, is a count of microseconds (<= 2^62).
  const double us = window_s * 1e6;
  window_us_ = !(us > 0.0) ? 0 : (us >= 4.6e18 ? (uint64_t{1} << 62) : static_cast<uint64_t>(std::llround(us)));
}

void ClockMapper::reset() {
  head_ = count_ = 0;
  has_last_ = false;
}

void ClockMapper::restart() {
  reset();
  ++restarts_;
}

__int128 ClockMapper::offset_difference(const Candidate& a, const Candidate& b) {
  return (static_cast<__int128>(a.receive_ns) - b.receive_ns) -
         (static_cast<__int128>(a.tick_us) - static_cast<__int128>(b.tick_us)) * 1000;
}

int64_t ClockMapper::offset_ns() const {
  if (count_ == 0) return 0;
  const Candidate& head = candidates_[head_];
  return saturate(static_cast<__int128>(head.receive_ns) - static_cast<__int128>(head.tick_us) * 1000);
}

int64_t ClockMapper::map(uint64_t tick_us, int64_t receive_ns) {
  if (has_last_ && tick_us < last_tick_) restart();  // back (the wrap 2^64-1 -> 0 included)
  const int capacity = static_cast<int>(candidates_.size());
  const Candidate sample{tick_us, receive_ns};
  if (!fixed_ || count_ == 0) {
    // Keep the candidates' offsets increasing: a new, smaller offset makes the larger ones
    // after it useless (they would never be the window's minimum again).
    while (count_ > 0 && offset_difference(candidates_[(head_ + count_ - 1) % capacity], sample) >= 0) --count_;
    if (count_ == capacity) {  // full (a window of more ticks than the capacity): drop the oldest
      head_ = (head_ + 1) % capacity;
      --count_;
    }
    candidates_[(head_ + count_) % capacity] = sample;
    ++count_;
    // Older than the window: out (ticks never decrease within a mapping, so tick - head's
    // tick is >= 0; the new sample itself is never out, so the loop ends).
    while (count_ > 1 && tick_us - candidates_[head_].tick_us > window_us_) {
      head_ = (head_ + 1) % capacity;
      --count_;
    }
  }
  const Candidate& head = candidates_[head_];
  __int128 stamp = static_cast<__int128>(head.receive_ns) + static_cast<__int128>(tick_us - head.tick_us) * 1000;
  if (stamp > kInt64Max || stamp < kInt64Min) {  // not a time: start again from this sample
    restart();
    candidates_[0] = sample;
    count_ = 1;
    stamp = receive_ns;
  }
  if (has_last_ && stamp <= last_stamp_) stamp = last_stamp_ == INT64_MAX ? INT64_MAX : last_stamp_ + 1;
  has_last_ = true;
  last_tick_ = tick_us;
  last_stamp_ = static_cast<int64_t>(stamp);
  return last_stamp_;
}

}  // namespace arash::driver
