// The lock-free rings (rt/ring.hpp) and the fault text's seqlock (rt/seqlock_text.hpp).
#include <atomic>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <thread>

#include "rt/ring.hpp"
#include "test/check.hpp"

using arash::SpscRing;

TEST(ring_capacity_must_be_a_power_of_two) {
  bool threw = false;
  try {
    SpscRing<int> ring(6);
  } catch (const std::invalid_argument&) {
    threw = true;
  }
  CHECK(threw);
  CHECK_EQ(SpscRing<int>(8).capacity(), 8u);
}

TEST(ring_full_drops_and_counts_then_wraps_in_order) {
  SpscRing<int> ring(4);
  for (int i = 0; i < 4; ++i) CHECK(ring.push(i));
  CHECK(ring.full());
  CHECK(!ring.push(99));
  CHECK_EQ(ring.dropped(), 1u);
  int value = -1;
  for (int i = 0; i < 4; ++i) {
    CHECK(ring.pop(value));
    CHECK_EQ(value, i);
  }
  CHECK(!ring.pop(value));
  for (int round = 0; round < 10; ++round) {  // past the end of the slots, many times
    CHECK(ring.push(round));
    CHECK(ring.pop(value));
    CHECK_EQ(value, round);
  }
  CHECK_EQ(ring.pushed(), 14u);
  CHECK_EQ(ring.size(), 0u);
}

TEST(ring_two_threads_keep_order_and_lose_nothing) {
  SpscRing<uint64_t> ring(64);
  constexpr uint64_t kCount = 200000;
  std::thread producer([&] {
    for (uint64_t i = 1; i <= kCount; ++i)
      while (!ring.push(i)) std::this_thread::yield();
  });
  uint64_t expected = 1, value = 0, out_of_order = 0;
  while (expected <= kCount) {
    if (!ring.pop(value)) {
      std::this_thread::yield();
      continue;
    }
    if (value != expected) ++out_of_order;
    expected = value + 1;
  }
  producer.join();
  CHECK_EQ(out_of_order, 0u);
  CHECK_EQ(value, kCount);
}
