#include "rt/realtime.hpp"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>

#include <cerrno>
#include <cstring>
#include <ctime>

namespace arash::rt {
namespace {

int64_t now_ns(clockid_t clock) {
  timespec ts{};
  clock_gettime(clock, &ts);
  return int64_t(ts.tv_sec) * 1000000000 + ts.tv_nsec;
}

// Touch a stack area so the loop never takes a page fault growing its stack.
void prefault_stack() {
  constexpr size_t kBytes = 64 * 1024;
  volatile unsigned char buffer[kBytes];
  for (size_t i = 0; i < kBytes; i += 4096) buffer[i] = 0;
}

void append(std::string& out, const std::string& text) {
  if (!out.empty()) out += "; ";
  out += text;
}

}  // namespace

std::string configure_this_thread(const ThreadSetup& setup) {
  std::string refused;
  if (setup.cpu >= 0) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(setup.cpu, &set);
    const int rc = pthread_setaffinity_np(pthread_self(), sizeof set, &set);
    if (rc != 0) append(refused, "CPU affinity " + std::to_string(setup.cpu) + " refused (" + std::strerror(rc) + ")");
  }
  // Memory first, at normal scheduling: mlockall faults in the whole (Python) process, about
  // 100 ms of kernel time here, and at SCHED_FIFO that time is taken from every real-time
  // thread of equal or lower priority on the CPU (seen: an emulator starting beside a running
  // one held the running board's tick thread off its CPU for 96 ms; issue 26).
  if (setup.lock_memory) {
    // MCL_CURRENT only: MCL_FUTURE would make every later allocation of the whole (Python)
    // process fail once the memlock limit is reached.
    if (mlockall(MCL_CURRENT) != 0) append(refused, std::string("mlockall refused (") + std::strerror(errno) + ")");
    prefault_stack();
  }
  if (setup.priority > 0) {
    sched_param param{};
    param.sched_priority = setup.priority;
    const int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &param);
    if (rc != 0)
      append(refused, "SCHED_FIFO " + std::to_string(setup.priority) + " refused (" + std::strerror(rc) + ")");
  }
  return refused;
}

int64_t monotonic_ns() { return now_ns(CLOCK_MONOTONIC); }
int64_t realtime_ns() { return now_ns(CLOCK_REALTIME); }
int64_t thread_cpu_ns() { return now_ns(CLOCK_THREAD_CPUTIME_ID); }

void sleep_until_ns(int64_t deadline_ns) {
  timespec ts{};
  ts.tv_sec = deadline_ns / 1000000000;
  ts.tv_nsec = deadline_ns % 1000000000;
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

LatencyHistogram::LatencyHistogram() : bins_(kBins) {}

void LatencyHistogram::add_ns(int64_t ns) {
  const int64_t us = ns < 0 ? 0 : ns / 1000;
  const size_t bin = static_cast<size_t>(us >= kBins - 1 ? kBins - 1 : us);
  bins_[bin].store(bins_[bin].load(std::memory_order_relaxed) + 1, std::memory_order_relaxed);
}

std::vector<uint64_t> LatencyHistogram::snapshot() const {
  std::vector<uint64_t> out(bins_.size());
  for (size_t i = 0; i < bins_.size(); ++i) out[i] = bins_[i].load(std::memory_order_relaxed);
  return out;
}

std::string IdlePoller::start(int cpu) {
  if (thread_.joinable()) return "";
  stop_.store(false);
  std::atomic<int> result{-1};
  std::string refused;
  thread_ = std::thread([this, cpu, &result, &refused] {
    std::string local = configure_this_thread({0, cpu, false});  // the CPU only
    sched_param param{};
    const int rc = pthread_setschedparam(pthread_self(), SCHED_IDLE, &param);
    if (rc != 0) append(local, std::string("SCHED_IDLE refused (") + std::strerror(rc) + ")");
    refused = local;
    result.store(local.empty() ? 0 : 1);
    if (!local.empty()) return;  // spinning unpinned or at normal priority would steal CPU time
    while (!stop_.load(std::memory_order_relaxed)) {
#if defined(__x86_64__) || defined(__i386__)
      __builtin_ia32_pause();
#elif defined(__aarch64__)
      asm volatile("yield");
#endif
    }
  });
  while (result.load() < 0) sleep_until_ns(monotonic_ns() + 100000);
  if (result.load() != 0) thread_.join();
  return refused;
}

void IdlePoller::stop() {
  stop_.store(true);
  if (thread_.joinable()) thread_.join();
}

}  // namespace arash::rt
