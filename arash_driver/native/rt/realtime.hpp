// Real-time set-up of the calling thread and the clocks the loops use. One home for what every
// native loop (the console core, the emulated board) needs; what is refused is reported, never
// fatal: a lab PC without rtprio limits still runs, with normal scheduling and a warning.
#pragma once

#include <atomic>
#include <cstdint>
#include <string>
#include <thread>
#include <vector>

namespace arash::rt {

struct ThreadSetup {
  int priority = 0;         // SCHED_FIFO priority 1..99; 0 = normal scheduling
  int cpu = -1;             // pin to this CPU; -1 = no pinning
  bool lock_memory = true;  // mlockall(MCL_CURRENT) and a pre-faulted stack
};

// Applies `setup` to the calling thread. Returns "" when everything was granted, else one line
// naming each refusal and its reason (e.g. "SCHED_FIFO 80 refused (Operation not permitted)").
std::string configure_this_thread(const ThreadSetup& setup);

// Clocks [ns]: CLOCK_MONOTONIC for timeouts and deadlines, CLOCK_REALTIME (= ROS time without
// sim time) for stamps.
int64_t monotonic_ns();
int64_t realtime_ns();
// CPU time the calling thread has run [ns] (CLOCK_THREAD_CPUTIME_ID).
int64_t thread_cpu_ns();
// Sleep until the CLOCK_MONOTONIC deadline (absolute, restarts on signals).
void sleep_until_ns(int64_t deadline_ns);

// Latency histogram in 1 us bins (0..1999, the last bin: 2 ms or more; a negative duration
// counts as 0), written by one thread, read by any (per bin atomically).
class LatencyHistogram {
 public:
  static constexpr int kBins = 2001;
  LatencyHistogram();
  void add_ns(int64_t ns);
  std::vector<uint64_t> snapshot() const;

 private:
  std::vector<std::atomic<uint64_t>> bins_;
};

// Keeps one CPU out of its idle state (HLT on a VM, C-states on a PC) with a thread at
// SCHED_IDLE that spins there: any other thread takes the CPU from it at once. Used only by the
// wake-up probe's experiment (--idle-poll): on this project's VM it helped for seconds and made
// ten minutes worse (the host sees the CPUs busy), so the console does not use it
// (docs/design/realtime.md). Stops in stop() or the destructor.
class IdlePoller {
 public:
  IdlePoller() = default;
  ~IdlePoller() { stop(); }
  IdlePoller(const IdlePoller&) = delete;
  IdlePoller& operator=(const IdlePoller&) = delete;
  // Starts spinning on `cpu`; returns "" or what was refused (the CPU, SCHED_IDLE).
  std::string start(int cpu);
  void stop();
  bool running() const { return thread_.joinable(); }

 private:
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

}  // namespace arash::rt
