#include "rt/wakeup_probe.hpp"

#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <ctime>
#include <mutex>
#include <stdexcept>
#include <thread>

namespace arash::probe {
namespace {

class Socket {
 public:
  Socket() : fd_(socket(AF_INET, SOCK_DGRAM, 0)) {
    if (fd_ < 0) throw std::runtime_error(std::string("wake-up probe: socket: ") + std::strerror(errno));
  }
  ~Socket() { close(fd_); }
  Socket(const Socket&) = delete;
  Socket& operator=(const Socket&) = delete;
  int fd() const { return fd_; }

 private:
  int fd_;
};

}  // namespace

WakeupProbeResult run_wakeup_probe(const WakeupProbeConfig& config) {
  Socket receiver_socket, sender_socket;
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (bind(receiver_socket.fd(), reinterpret_cast<sockaddr*>(&address), sizeof address) != 0)
    throw std::runtime_error(std::string("wake-up probe: bind 127.0.0.1: ") + std::strerror(errno));
  socklen_t length = sizeof address;
  if (getsockname(receiver_socket.fd(), reinterpret_cast<sockaddr*>(&address), &length) != 0)
    throw std::runtime_error(std::string("wake-up probe: getsockname: ") + std::strerror(errno));
  const int on = 1;
  if (setsockopt(receiver_socket.fd(), SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on) != 0)
    throw std::runtime_error(std::string("wake-up probe: setsockopt(SO_TIMESTAMPNS): ") + std::strerror(errno));

  WakeupProbeResult result;
  rt::LatencyHistogram wakeup;
  std::mutex refusals_mutex;
  const auto note_refusals = [&](const char* who, const std::string& refused) {
    if (refused.empty()) return;
    std::lock_guard<std::mutex> lock(refusals_mutex);
    if (!result.refusals.empty()) result.refusals += "; ";
    result.refusals += std::string(who) + ": " + refused;
  };
  const int64_t period_ns = static_cast<int64_t>(config.period * 1e9);
  std::atomic<bool> done{false};
  std::atomic<uint64_t> sent{0};
  std::atomic<bool> receiver_ready{false};  // its set-up (mlockall of the process) takes ms

  rt::IdlePoller receiver_poller, sender_poller;
  if (config.idle_poll_receiver) note_refusals("idle poll", receiver_poller.start(config.receiver.cpu));
  if (config.idle_poll_sender) note_refusals("idle poll", sender_poller.start(config.sender.cpu));
  std::thread sender([&] {
    note_refusals("sender", rt::configure_this_thread(config.sender));
    while (!receiver_ready.load()) rt::sleep_until_ns(rt::monotonic_ns() + 1000000);
    const char payload[64] = {0};
    const int64_t end_ns = rt::monotonic_ns() + static_cast<int64_t>(config.seconds * 1e9);
    int64_t next = rt::monotonic_ns() + period_ns;
    while (next < end_ns) {
      rt::sleep_until_ns(next);
      if (rt::monotonic_ns() - next > period_ns) ++result.sender_late;
      sendto(sender_socket.fd(), payload, sizeof payload, 0, reinterpret_cast<const sockaddr*>(&address),
             sizeof address);
      sent.fetch_add(1);
      next += period_ns;
    }
    done.store(true);
  });
  std::thread receiver([&] {
    note_refusals("receiver", rt::configure_this_thread(config.receiver));
    receiver_ready.store(true);
    alignas(8) char buffer[64];
    alignas(8) char control[CMSG_SPACE(sizeof(timespec))];
    int64_t give_up = 0;  // once the sender is done: what is still in flight, then stop
    while (true) {
      if (done.load()) {
        if (result.received >= sent.load()) break;
        if (give_up == 0) give_up = rt::monotonic_ns() + 200000000;
        if (rt::monotonic_ns() > give_up) break;
      }
      pollfd entry{receiver_socket.fd(), POLLIN, 0};
      if (::poll(&entry, 1, 50) <= 0) continue;
      const int64_t awake = rt::realtime_ns();
      while (true) {
        iovec vector{buffer, sizeof buffer};
        msghdr message{};
        message.msg_iov = &vector;
        message.msg_iovlen = 1;
        message.msg_control = control;
        message.msg_controllen = sizeof control;
        if (recvmsg(receiver_socket.fd(), &message, MSG_DONTWAIT) < 0) break;
        ++result.received;
        for (cmsghdr* c = CMSG_FIRSTHDR(&message); c != nullptr; c = CMSG_NXTHDR(&message, c)) {
          if (c->cmsg_level != SOL_SOCKET || c->cmsg_type != SO_TIMESTAMPNS) continue;
          timespec stamp;
          std::memcpy(&stamp, CMSG_DATA(c), sizeof stamp);
          wakeup.add_ns(awake - (int64_t(stamp.tv_sec) * 1000000000 + stamp.tv_nsec));
        }
      }
    }
  });
  sender.join();
  receiver.join();
  result.sent = sent.load();
  result.wakeup_us = wakeup.snapshot();
  return result;
}

}  // namespace arash::probe
