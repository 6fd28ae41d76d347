// The floor under the console's freshness: a host with no ROS and no Python that answers each
// STATE at once (an ENABLE COMMAND with zero current and state_seq = that STATE's seq;
// RESET_FAULT after a watchdog trip), in one thread at the core's CPU and priority. What the
// emulated board counts for it is what this machine gives any host; the real-time benchmark
// prints the console's misses as a multiple of it (arash_control.realtime_benchmark).
//
//   arash_floor_host --port PORT [--host 127.0.0.1] [--seconds S] [--cpu N] [--priority P]
//
// Ends after S seconds, on SIGINT/SIGTERM, or when the board is silent for 2 s after its first
// STATE; prints one line: "FLOOR HOST states=N commands=N invalid=N trips_seen=N".
// Built by ros_ws/setup.sh (CMake, arash_driver/CMakeLists.txt) into .venv/bin.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include "protocol/protocol.hpp"
#include "rt/realtime.hpp"

namespace proto = arash::protocol;

namespace {
volatile std::sig_atomic_t g_stop = 0;
void on_signal(int) { g_stop = 1; }
}  // namespace

int main(int argc, char** argv) {
  std::string host = "127.0.0.1";
  int port = 0, cpu = -1, priority = 0;
  double seconds = 1e9;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string key = argv[i];
    if (key == "--host")
      host = argv[i + 1];
    else if (key == "--port")
      port = std::atoi(argv[i + 1]);
    else if (key == "--seconds")
      seconds = std::atof(argv[i + 1]);
    else if (key == "--cpu")
      cpu = std::atoi(argv[i + 1]);
    else if (key == "--priority")
      priority = std::atoi(argv[i + 1]);
    else {
      std::fprintf(stderr, "arash_floor_host: unknown option %s\n", argv[i]);
      return 2;
    }
  }
  if (port <= 0 || port > 65535) {
    std::fprintf(stderr, "arash_floor_host: --port PORT is required\n");
    return 2;
  }
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  const std::string refused = arash::rt::configure_this_thread({priority, cpu, true});
  std::fprintf(stderr, "arash_floor_host: CPU %d, %s%s%s\n", cpu,
               priority > 0 ? ("SCHED_FIFO " + std::to_string(priority)).c_str() : "normal scheduling",
               refused.empty() ? "" : "; refused: ", refused.c_str());
  const int sock = socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in board{};
  board.sin_family = AF_INET;
  board.sin_port = htons(static_cast<uint16_t>(port));
  if (sock < 0 || inet_pton(AF_INET, host.c_str(), &board.sin_addr) != 1 ||
      connect(sock, reinterpret_cast<sockaddr*>(&board), sizeof board) != 0) {
    std::perror("arash_floor_host: socket");
    return 1;
  }
  uint8_t out[proto::kCommandSize], in[2048];
  proto::Command command;
  command.seq = 1;  // the hello: the board starts streaming to the sender of a valid COMMAND
  proto::encode_command(command, out);
  send(sock, out, sizeof out, 0);
  unsigned long states = 0, commands = 1, invalid = 0, trips = 0;
  const int64_t end_ns = arash::rt::monotonic_ns() + static_cast<int64_t>(seconds * 1e9);
  int64_t last_ns = arash::rt::monotonic_ns();
  while (!g_stop && arash::rt::monotonic_ns() < end_ns) {
    pollfd fd{sock, POLLIN, 0};
    if (poll(&fd, 1, 100) <= 0) {
      if (arash::rt::monotonic_ns() - last_ns > (states ? 2000000000LL : 10000000000LL)) break;
      continue;
    }
    const ssize_t size = recv(sock, in, sizeof in, MSG_DONTWAIT);
    if (size <= 0) continue;
    proto::State state;
    if (proto::decode_state(in, static_cast<size_t>(size), state) != proto::Reason::Ok) {
      ++invalid;
      continue;
    }
    last_ns = arash::rt::monotonic_ns();
    ++states;
    const bool tripped = (state.status & proto::kStatusWatchdog) != 0;
    trips += tripped;
    command.seq = proto::seq_next(command.seq);
    command.state_seq = state.seq;
    command.flags = proto::kFlagEnable | (tripped ? proto::kFlagResetFault : 0);
    proto::encode_command(command, out);
    if (send(sock, out, sizeof out, 0) == static_cast<ssize_t>(sizeof out)) ++commands;
  }
  close(sock);
  std::printf("FLOOR HOST states=%lu commands=%lu invalid=%lu trips_seen=%lu\n", states, commands, invalid, trips);
  return 0;
}
