// A short text handed from one real-time writer to any number of readers without a lock: a
// seqlock over atomic words. The writer never waits and never allocates (a sequence number made
// odd, the words stored, the number made even); a reader copies the words and keeps the copy
// only when the sequence was even and unchanged around it, else it copies again. Meant for
// texts that change rarely (the driver's fault reason): a reader retries only while a write is
// under way, which takes a few hundred nanoseconds.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <thread>

namespace arash::rt {

template <size_t Capacity>  // bytes, the terminating NUL included
class SeqlockText {
  static_assert(Capacity >= 8 && Capacity % 8 == 0, "SeqlockText capacity: a multiple of 8 bytes");

 public:
  // Writer side (one thread). Stores `text`, cut to Capacity - 1 bytes. Returns false, storing
  // nothing, when `text` equals what this writer stored last (the real-time path calls it at
  // every cycle and pays for a store only when the text changed).
  bool write(const char* text) noexcept {
    char next[Capacity] = {0};
    for (size_t i = 0; i + 1 < Capacity && text[i] != '\0'; ++i) next[i] = text[i];
    if (std::memcmp(next, last_, Capacity) == 0) return false;
    std::memcpy(last_, next, Capacity);
    const uint64_t start = sequence_.load(std::memory_order_relaxed);
    sequence_.store(start + 1, std::memory_order_relaxed);  // odd: a write is under way
    std::atomic_thread_fence(std::memory_order_release);
    for (size_t w = 0; w < kWords; ++w) {
      uint64_t word;
      std::memcpy(&word, next + 8 * w, 8);
      words_[w].store(word, std::memory_order_relaxed);
    }
    sequence_.store(start + 2, std::memory_order_release);  // even: done
    return true;
  }

  // Reader side (any thread, never the real-time one: it may retry). Copies the newest whole
  // text into `out` (Capacity bytes, NUL-terminated); returns the number of retries it took.
  int read(char* out) const noexcept {
    for (int retries = 0;; ++retries) {
      const uint64_t before = sequence_.load(std::memory_order_acquire);
      if ((before & 1u) == 0) {
        for (size_t w = 0; w < kWords; ++w) {
          const uint64_t word = words_[w].load(std::memory_order_relaxed);
          std::memcpy(out + 8 * w, &word, 8);
        }
        std::atomic_thread_fence(std::memory_order_acquire);
        if (sequence_.load(std::memory_order_relaxed) == before) {
          out[Capacity - 1] = '\0';
          return retries;
        }
      }
      std::this_thread::yield();  // a write is under way: let the writer finish it
    }
  }

  std::string read() const {
    char text[Capacity];
    read(text);
    return text;
  }

  // Writes completed so far (twice the sequence's halves; a reader's hint that a text changed).
  uint64_t writes() const noexcept { return sequence_.load(std::memory_order_acquire) / 2; }

 private:
  static constexpr size_t kWords = Capacity / 8;
  std::atomic<uint64_t> sequence_{0};
  std::atomic<uint64_t> words_[kWords] = {};
  char last_[Capacity] = {0};  // the writer's own copy of what it stored last (writer thread only)
};

}  // namespace arash::rt
