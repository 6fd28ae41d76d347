// The machine's floor under the core's answer time: how late a real-time thread blocked on a
// loopback UDP socket wakes for a datagram, with no console at all. A sender thread (the
// board's stand-in: its CPU and priority) sends one datagram per period; a receiver thread (the
// core's CPU and priority) blocks in poll() and takes it. The figure is the core's own
// "wake-up" (the kernel's receive stamp to poll returning), measured the same way.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "rt/realtime.hpp"

namespace arash::probe {

struct WakeupProbeConfig {
  double seconds = 10.0;
  double period = 0.001;            // s between datagrams
  rt::ThreadSetup sender;           // the board's stand-in
  rt::ThreadSetup receiver;         // the core's stand-in
  bool idle_poll_receiver = false;  // rt::IdlePoller on the receiver's CPU (needs its cpu)
  bool idle_poll_sender = false;    // and on the sender's
};

struct WakeupProbeResult {
  std::vector<uint64_t> wakeup_us;  // 1 us bins, the last: 2 ms or more
  uint64_t sent = 0;
  uint64_t received = 0;
  uint64_t sender_late = 0;  // periods the sender itself woke more than a period late
  std::string refusals;      // what the thread set-up was refused ("" = all granted)
};

// Runs the probe (blocks for `seconds`). Throws std::runtime_error when a socket cannot be
// opened or bound.
WakeupProbeResult run_wakeup_probe(const WakeupProbeConfig& config);

}  // namespace arash::probe
