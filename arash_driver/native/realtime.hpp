// Real-time set-up of the calling thread and the clocks the loops use. One home for what every
// native loop (the console core, the emulated board) needs; what is refused is reported, never
// fatal: a lab PC without rtprio limits still runs, with normal scheduling and a warning.
#pragma once

#include <cstdint>
#include <string>

namespace arash::rt {

struct ThreadSetup {
  int priority = 0;  // SCHED_FIFO priority 1..99; 0 = normal scheduling
  int cpu = -1;      // pin to this CPU; -1 = no pinning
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

}  // namespace arash::rt
