// rt::UniqueFd (rt/unique_fd.hpp): the descriptor is closed when its owner goes, moved with it,
// and kept open only when released.
#include <fcntl.h>
#include <unistd.h>

#include <utility>

#include "rt/unique_fd.hpp"
#include "test/check.hpp"

using arash::rt::UniqueFd;

namespace {
bool is_open(int fd) { return fcntl(fd, F_GETFD) != -1; }
}  // namespace

TEST(unique_fd_closes_moves_and_releases) {
  int raw = -1;
  {
    UniqueFd fd(::open("/dev/null", O_RDONLY | O_CLOEXEC));
    CHECK(fd.valid());
    raw = fd.get();
    CHECK(is_open(raw));
  }
  CHECK(!is_open(raw));  // closed with its owner (a throwing constructor's members included)

  UniqueFd first(::open("/dev/null", O_RDONLY | O_CLOEXEC));
  raw = first.get();
  UniqueFd second(std::move(first));
  CHECK(!first.valid());
  CHECK_EQ(second.get(), raw);
  second = UniqueFd();  // move-assigning "none" closes the one held
  CHECK(!is_open(raw));

  UniqueFd kept(::open("/dev/null", O_RDONLY | O_CLOEXEC));
  raw = kept.release();
  CHECK(!kept.valid());
  CHECK(is_open(raw));  // released: the caller's to close
  ::close(raw);
}
