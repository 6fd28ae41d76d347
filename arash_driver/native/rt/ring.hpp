// Lock-free single-producer/single-consumer ring of trivially copyable records: the only way
// data crosses between a real-time thread and Python. push() and pop() never block and never
// allocate; the capacity is fixed at construction (a power of two). A full ring refuses the
// record (the producer counts it): the real-time side never waits for a slow consumer.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <type_traits>

namespace arash {

template <typename T>
class SpscRing {
  static_assert(std::is_trivially_copyable<T>::value, "ring records are copied as bytes");

 public:
  explicit SpscRing(size_t capacity) {
    if (capacity < 2 || (capacity & (capacity - 1)) != 0)
      throw std::invalid_argument("SpscRing capacity must be a power of two >= 2");
    mask_ = capacity - 1;
    slots_ = std::unique_ptr<T[]>(new T[capacity]());
  }

  size_t capacity() const { return mask_ + 1; }

  // Producer side. False (and the record dropped) when the ring is full.
  bool push(const T& record) {
    const uint64_t head = head_.load(std::memory_order_relaxed);
    if (head - tail_cache_ > mask_) {
      tail_cache_ = tail_.load(std::memory_order_acquire);
      if (head - tail_cache_ > mask_) {
        dropped_.fetch_add(1, std::memory_order_relaxed);
        return false;
      }
    }
    slots_[head & mask_] = record;
    head_.store(head + 1, std::memory_order_release);
    return true;
  }

  // Consumer side. False when empty.
  bool pop(T& record) {
    const uint64_t tail = tail_.load(std::memory_order_relaxed);
    if (tail == head_cache_) {
      head_cache_ = head_.load(std::memory_order_acquire);
      if (tail == head_cache_) return false;
    }
    record = slots_[tail & mask_];
    tail_.store(tail + 1, std::memory_order_release);
    return true;
  }

  // Producer side: no room for another record (a lock-step producer waits instead of dropping).
  bool full() const { return head_.load(std::memory_order_relaxed) - tail_.load(std::memory_order_acquire) > mask_; }

  // Records waiting (a snapshot; exact only from the consumer's thread).
  size_t size() const {
    return static_cast<size_t>(head_.load(std::memory_order_acquire) - tail_.load(std::memory_order_acquire));
  }
  uint64_t pushed() const { return head_.load(std::memory_order_acquire); }
  uint64_t dropped() const { return dropped_.load(std::memory_order_relaxed); }

 private:
  alignas(64) std::atomic<uint64_t> head_{0};
  uint64_t tail_cache_ = 0;  // producer's copy of tail_
  alignas(64) std::atomic<uint64_t> tail_{0};
  uint64_t head_cache_ = 0;  // consumer's copy of head_
  alignas(64) std::atomic<uint64_t> dropped_{0};
  size_t mask_ = 0;
  std::unique_ptr<T[]> slots_;
};

// A ring with several producers on the non-real-time side (Python threads: service callbacks,
// subscriptions, parameter callbacks): they serialise on a mutex among themselves; the
// real-time consumer never touches the mutex.
template <typename T>
class MpscRing {
 public:
  explicit MpscRing(size_t capacity) : ring_(capacity) {}
  bool push(const T& record) {
    std::lock_guard<std::mutex> lock(producers_);
    return ring_.push(record);
  }
  bool pop(T& record) { return ring_.pop(record); }
  size_t size() const { return ring_.size(); }
  uint64_t dropped() const { return ring_.dropped(); }

 private:
  std::mutex producers_;
  SpscRing<T> ring_;
};

}  // namespace arash
