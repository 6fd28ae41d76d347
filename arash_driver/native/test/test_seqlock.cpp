// The fault text's lock-free hand-over (rt/seqlock_text.hpp): whole texts only, cut to fit, and
// a reader never sees a mix of two writes while a writer changes it as fast as it can.
#include <atomic>
#include <string>
#include <thread>

#include "rt/seqlock_text.hpp"
#include "test/check.hpp"

using arash::rt::SeqlockText;

TEST(seqlock_text_hands_over_whole_texts) {
  SeqlockText<200> text;
  CHECK(text.read().empty());
  CHECK(text.write("watchdog: no COMMAND for 0.1 s"));
  CHECK(text.read() == "watchdog: no COMMAND for 0.1 s");
  CHECK(!text.write("watchdog: no COMMAND for 0.1 s"));  // unchanged: nothing stored
  CHECK_EQ(text.writes(), 1u);
  CHECK(text.write(""));
  CHECK(text.read().empty());
  const std::string long_text(500, 'x');
  CHECK(text.write(long_text.c_str()));
  CHECK(text.read() == std::string(199, 'x'));  // cut to the capacity, NUL kept
}

TEST(seqlock_text_reader_never_sees_a_torn_write) {
  SeqlockText<200> text;
  const std::string a(199, 'a'), b(37, 'b');
  std::atomic<bool> done{false};
  std::thread writer([&] {
    for (int i = 0; i < 200000; ++i) text.write((i % 2 == 0 ? a : b).c_str());
    done.store(true);
  });
  long torn = 0, reads = 0;
  while (!done.load()) {
    const std::string seen = text.read();
    ++reads;
    if (!(seen.empty() || seen == a || seen == b)) ++torn;
  }
  writer.join();
  CHECK(reads > 0);
  CHECK_EQ(torn, 0);
}
