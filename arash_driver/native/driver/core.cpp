#include "driver/core.hpp"

#include <arpa/inet.h>
#include <dlfcn.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <sys/eventfd.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <stdexcept>

namespace arash::core {

namespace {

constexpr int kBatch = 64;  // datagrams taken from the socket at once
constexpr size_t kDatagramBytes = 256;
constexpr double kDeactivateWait = 0.02;  // s: let the next STATE be answered with ENABLE clear

rt::UniqueFd make_eventfd() {
  rt::UniqueFd fd(eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC));
  if (!fd.valid()) throw std::runtime_error(std::string("eventfd failed: ") + std::strerror(errno));
  return fd;
}

// setsockopt(level, name) = value, or std::runtime_error naming the option.
void set_socket_option(int fd, int level, int name, int value, const char* what) {
  if (setsockopt(fd, level, name, &value, sizeof value) != 0)
    throw std::runtime_error(std::string("setsockopt(") + what + ") failed: " + std::strerror(errno));
}

// Reads an eventfd until it is empty. False (errno set) on a failure other than EAGAIN (empty)
// or EINTR (the next poll finds it readable again).
bool drain_fd(int fd) {
  uint64_t value;
  while (read(fd, &value, sizeof value) == static_cast<ssize_t>(sizeof value)) {
  }
  return errno == EAGAIN || errno == EINTR;
}

// Posts one wake-up to an eventfd. False (errno set) on a failure; EAGAIN (the counter at its
// maximum) leaves the fd readable, so its reader wakes anyway: not one.
bool post_fd(int fd) {
  const uint64_t one = 1;
  return write(fd, &one, sizeof one) == static_cast<ssize_t>(sizeof one) || errno == EAGAIN;
}

int64_t seconds_to_ns(double seconds) { return static_cast<int64_t>(seconds * 1e9); }

// Times the calling thread was preempted (getrusage's ru_nivcsw; no allocation).
int64_t involuntary_switches() {
  rusage usage{};
  // Fails only on a bad argument (EINVAL, EFAULT); the trace then reads 0.
  return getrusage(RUSAGE_THREAD, &usage) == 0 ? usage.ru_nivcsw : 0;
}

// The kernel's receive stamp of a datagram (SO_TIMESTAMPNS, CLOCK_REALTIME [ns]); `fallback_ns`
// when the message carries none.
int64_t kernel_receive_ns(msghdr& header, int64_t fallback_ns) {
  int64_t receive_ns = fallback_ns;
  for (cmsghdr* c = CMSG_FIRSTHDR(&header); c != nullptr; c = CMSG_NXTHDR(&header, c)) {
    if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_TIMESTAMPNS) {
      timespec stamp;
      std::memcpy(&stamp, CMSG_DATA(c), sizeof stamp);
      receive_ns = int64_t(stamp.tv_sec) * 1000000000 + stamp.tv_nsec;
    }
  }
  return receive_ns;
}

}  // namespace

Core::Core(const CoreConfig& config, std::unique_ptr<InCoreController> controller)
    : config_(config),
      logic_(config.driver),
      controller_(std::move(controller)),
      requests_(64),
      replies_(64),
      efforts_(1024),
      follows_(256),
      events_(config.event_capacity),
      slow_answers_(config.slow_answer_capacity) {
  in_addr board{};
  if (inet_pton(AF_INET, config.board_host.c_str(), &board) != 1)
    throw std::runtime_error("board_host '" + config.board_host + "' is not a numeric IPv4 address");
  board_ip_ = board.s_addr;
  board_port_ = htons(static_cast<uint16_t>(config.board_port));
  in_addr local{};
  if (inet_pton(AF_INET, config.local_host.c_str(), &local) != 1)
    throw std::runtime_error("local_host '" + config.local_host + "' is not a numeric IPv4 address");

  // Every descriptor is owned (rt::UniqueFd): one opened before a throw below is closed.
  socket_.reset(::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0));
  if (!socket_.valid()) throw std::runtime_error(std::string("socket failed: ") + std::strerror(errno));
  set_socket_option(socket_.get(), SOL_SOCKET, SO_RCVBUF, 1 << 20, "SO_RCVBUF");
  set_socket_option(socket_.get(), SOL_SOCKET, SO_TIMESTAMPNS, 1, "SO_TIMESTAMPNS");
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr = local;
  address.sin_port = htons(static_cast<uint16_t>(config.local_port));
  if (bind(socket_.get(), reinterpret_cast<sockaddr*>(&address), sizeof address) != 0) {
    const int error = errno;
    throw std::runtime_error("cannot bind UDP " + config.local_host + ":" + std::to_string(config.local_port) + ": " +
                             std::strerror(error));
  }
  socklen_t length = sizeof address;
  if (getsockname(socket_.get(), reinterpret_cast<sockaddr*>(&address), &length) != 0)
    throw std::runtime_error(std::string("getsockname failed: ") + std::strerror(errno));
  local_port_ = ntohs(address.sin_port);
  wake_fd_ = make_eventfd();
  reply_fd_ = make_eventfd();
  event_fd_ = make_eventfd();
}

Core::~Core() { stop(); }  // the descriptors close with their owners, after the loop ended

int Core::add_sample_consumer(size_t capacity, bool before_command) {
  if (running_.load()) throw std::runtime_error("add_sample_consumer must be called before start()");
  sample_rings_.push_back(std::make_unique<SpscRing<SampleRecord>>(capacity));
  sample_before_command_.push_back(before_command ? 1 : 0);
  sample_fds_.push_back(make_eventfd());
  sample_consumers_.push_back(std::make_unique<std::mutex>());
  return static_cast<int>(sample_rings_.size()) - 1;
}

uint64_t PeerMailbox::store(const PeerState& state) noexcept {
  const uint64_t start = sequence_.load(std::memory_order_relaxed) & ~uint64_t{1};
  sequence_.store(start + 1, std::memory_order_relaxed);  // odd: a write is in progress
  std::atomic_thread_fence(std::memory_order_release);
  stamp_ns_.store(state.stamp_ns, std::memory_order_relaxed);
  for (int a = 0; a < 3; ++a) {
    values_[a].store(state.position[a], std::memory_order_relaxed);
    values_[3 + a].store(state.velocity[a], std::memory_order_relaxed);
  }
  return start;
}

void PeerMailbox::write(const PeerState& state) noexcept {
  sequence_.store(store(state) + 2, std::memory_order_release);  // even: done
}

void PeerMailbox::write_open_for_test(const PeerState& state) noexcept { store(state); }

uint64_t PeerMailbox::read(PeerState& state) const noexcept {
  // Never spins: the writer may be a normal-priority thread preempted on this CPU by the
  // SCHED_FIFO reader in the middle of a write, and a reader that waited for it would hold the
  // CPU until the kernel's real-time throttling (0.95 s of every second) let the writer finish.
  const uint64_t before = sequence_.load(std::memory_order_acquire);
  if (before == 0 || (before & 1u)) return 0;  // none yet, or a write in progress
  PeerState copy;
  copy.stamp_ns = stamp_ns_.load(std::memory_order_relaxed);
  for (int a = 0; a < 3; ++a) {
    copy.position[a] = values_[a].load(std::memory_order_relaxed);
    copy.velocity[a] = values_[3 + a].load(std::memory_order_relaxed);
  }
  std::atomic_thread_fence(std::memory_order_acquire);
  if (sequence_.load(std::memory_order_relaxed) != before) return 0;  // overwritten meanwhile
  state = copy;
  return before / 2;
}

void Core::set_peer_mailboxes(std::shared_ptr<PeerMailbox> out, std::shared_ptr<PeerMailbox> in) {
  if (running_.load()) throw std::runtime_error("set_peer_mailboxes must be called before start()");
  peer_out_ = std::move(out);
  peer_in_ = std::move(in);
}

void Core::set_renderer(std::unique_ptr<InCoreRenderer> renderer) {
  if (running_.load()) throw std::runtime_error("set_renderer must be called before start()");
  renderer_ = std::move(renderer);
}

void Core::start() {
  if (running_.load()) return;
  stop_.store(false);
  setup_done_.store(false);  // refusals_ is the new loop thread's until it has set itself up
  running_.store(true);
  // The loop thread blocks every signal: handlers run in Python's main thread.
  sigset_t all, previous;
  sigfillset(&all);
  pthread_sigmask(SIG_BLOCK, &all, &previous);
  thread_ = std::thread([this] { loop(); });
  pthread_sigmask(SIG_SETMASK, &previous, nullptr);
  // Back once the loop applied its thread set-up, so that its refusals are known (bounded:
  // mlockall of a large process takes a while).
  const int64_t give_up = rt::monotonic_ns() + 5000000000LL;
  while (!setup_done_.load() && running_.load() && rt::monotonic_ns() < give_up)
    rt::sleep_until_ns(rt::monotonic_ns() + 1000000);
}

void Core::stop() {
  if (!thread_.joinable()) return;
  stop_.store(true);
  // Python's thread: a failed post (errno) only delays the stop to the loop's next wake-up
  // (a STATE, the housekeeping period).
  (void)post_fd(wake_fd_.get());
  thread_.join();
  running_.store(false);
}

std::string Core::thread_setup_refusals() const {
  // Written once by the loop thread before setup_done_; "" until then (as before the set-up).
  return setup_done_.load() ? refusals_ : std::string();
}

std::string Core::fault_reason() const { return published_fault_.read(); }

void Core::wake(int fd) {
  if (post_fd(fd)) return;
  const int error = errno;
  logic_.note_io_error(driver::IoCall::EventFd, rt::monotonic_ns(), error);
}

Core::Wait Core::wait_fd(int fd, double timeout_s) {
  pollfd entry{fd, POLLIN, 0};
  const int timeout_ms = timeout_s <= 0 ? 0 : static_cast<int>(timeout_s * 1000.0 + 0.999);
  const int rc = ::poll(&entry, 1, timeout_ms);
  if (rc < 0) return errno == EINTR ? Wait::TimedOut : Wait::PollFailed;
  if (rc == 0) return Wait::TimedOut;
  if (entry.revents & POLLNVAL) {
    errno = EBADF;
    return Wait::PollFailed;
  }
  return drain_fd(fd) ? Wait::Ready : Wait::ReadFailed;
}

void Core::note_wait(Wait result, int64_t mono_ns) {
  const int error = errno;
  if (result == Wait::PollFailed) logic_.note_io_error(driver::IoCall::Poll, mono_ns, error);
  if (result == Wait::ReadFailed) logic_.note_io_error(driver::IoCall::EventFd, mono_ns, error);
}

// ------------------------------------------------------------------ Python side
bool make_request(uint64_t id, RequestKind kind, const uint8_t* payload, size_t size, Request& request, Reply& reply) {
  request.id = id;
  request.kind = kind;
  if (size > sizeof request.payload) {
    std::snprintf(reply.message, sizeof reply.message, "request payload of %zu bytes is too large", size);
    return false;
  }
  if (size > 0) std::memcpy(request.payload, payload, size);
  return true;
}

Reply Core::call(RequestKind kind, const uint8_t* payload, size_t size, double timeout_s) {
  std::lock_guard<std::mutex> lock(call_mutex_);
  Reply reply;
  if (!running_.load()) {
    std::snprintf(reply.message, sizeof reply.message, "the real-time core is not running");
    return reply;
  }
  Request request;
  if (!make_request(next_request_id_++, kind, payload, size, request, reply)) return reply;
  if (!requests_.push(request)) {
    std::snprintf(reply.message, sizeof reply.message, "the real-time core's request queue is full");
    return reply;
  }
  // Python's thread: a failed post (errno) only delays the request to the loop's next wake-up;
  // a failed wait below ends at the deadline.
  (void)post_fd(wake_fd_.get());
  const int64_t deadline = rt::monotonic_ns() + seconds_to_ns(timeout_s);
  while (true) {
    Reply candidate;
    while (replies_.pop(candidate)) {
      if (candidate.id == request.id) return candidate;  // earlier ids: callers that gave up
    }
    const int64_t left = deadline - rt::monotonic_ns();
    if (left <= 0 || !running_.load()) break;
    wait_fd(reply_fd_.get(), static_cast<double>(left) / 1e9);
  }
  std::snprintf(reply.message, sizeof reply.message, "the real-time core did not answer within %.1f s", timeout_s);
  return reply;
}

bool Core::submit_effort(const EffortRecord& record) {
  const bool ok = efforts_.push(record);
  if (ok) (void)post_fd(wake_fd_.get());  // not the loop's thread: as in call()
  return ok;
}

bool Core::submit_follow(const FollowRecord& record) {
  const bool ok = follows_.push(record);
  if (ok) (void)post_fd(wake_fd_.get());  // not the loop's thread: as in call()
  return ok;
}

size_t Core::take_samples(int consumer, SampleRecord* out, size_t max_count, double timeout_s) {
  if (consumer < 0 || consumer >= static_cast<int>(sample_rings_.size())) return 0;
  std::lock_guard<std::mutex> lock(*sample_consumers_[static_cast<size_t>(consumer)]);
  auto& ring = *sample_rings_[static_cast<size_t>(consumer)];
  size_t count = 0;
  while (count < max_count && ring.pop(out[count])) ++count;
  if (count == 0 && timeout_s > 0) {
    wait_fd(sample_fds_[static_cast<size_t>(consumer)].get(), timeout_s);
    while (count < max_count && ring.pop(out[count])) ++count;
  }
  return count;
}

size_t Core::take_events(EventRecord* out, size_t max_count, double timeout_s) {
  std::lock_guard<std::mutex> lock(events_consumer_);
  size_t count = 0;
  while (count < max_count && events_.pop(out[count])) ++count;
  if (count == 0 && timeout_s > 0) {
    wait_fd(event_fd_.get(), timeout_s);
    while (count < max_count && events_.pop(out[count])) ++count;
  }
  return count;
}

std::vector<uint64_t> Core::awake_to_send_histogram() const { return awake_to_send_us_.snapshot(); }

size_t Core::take_slow_answers(SlowAnswer* out, size_t max_count) {
  std::lock_guard<std::mutex> lock(slow_answers_consumer_);
  size_t count = 0;
  while (count < max_count && slow_answers_.pop(out[count])) ++count;
  return count;
}

uint64_t Core::samples_dropped(int consumer) const {
  if (consumer < 0 || consumer >= static_cast<int>(sample_rings_.size())) return 0;
  return sample_rings_[static_cast<size_t>(consumer)]->dropped();
}

void Core::latency_histograms(std::vector<uint64_t>& receive_to_send, std::vector<uint64_t>& wakeup) const {
  receive_to_send = receive_to_send_us_.snapshot();
  wakeup = wakeup_us_.snapshot();
}

// ------------------------------------------------------------------ the loop's pieces
void Core::push_event(const EventRecord& record) {
  while (config_.driver.lockstep && events_.full() && !stop_.load(std::memory_order_relaxed)) {
    wake(event_fd_.get());
    rt::sleep_until_ns(rt::monotonic_ns() + 200000);
  }
  if (events_.push(record)) wake(event_fd_.get());
}

void Core::publish_events() {
  EventRecord record;
  OperatingState state;
  if (logic_.take_state_change(state)) {
    record.kind = EventKind::StateChange;
    record.op_state = state;
    push_event(record);
  }
  record.kind = EventKind::Log;
  while (logic_.pop_log(record.log)) push_event(record);
  if (controller_ != nullptr) {
    record.kind = EventKind::ControllerReport;
    while (controller_->pop_report(record.log)) push_event(record);
  }
  published_state_.store(logic_.op_state(), std::memory_order_relaxed);
  published_status_.store(logic_.board_status(), std::memory_order_relaxed);
  published_fault_.write(logic_.fault_reason());  // stores only a changed text; never waits
}

void Core::push_records(const SampleRecord* records, int count, Rings rings) {
  const bool lockstep = config_.driver.lockstep;
  for (size_t c = 0; c < sample_rings_.size(); ++c) {
    if (rings != Rings::All && (sample_before_command_[c] != 0) != (rings == Rings::BeforeCommand)) continue;
    auto& ring = *sample_rings_[c];
    bool pushed = false;
    for (int i = 0; i < count; ++i) {
      // Lock-step has no deadline and promises every sample to every consumer: wait for room
      // (the board waits for us). In real time a full ring drops the record (counted).
      while (lockstep && ring.full() && !stop_.load(std::memory_order_relaxed)) {
        wake(sample_fds_[c].get());
        rt::sleep_until_ns(rt::monotonic_ns() + 200000);
      }
      pushed |= ring.push(records[i]);
    }
    if (pushed) wake(sample_fds_[c].get());
  }
}

void Core::send(const driver::Outgoing& out, int64_t mono_ns) {
  sockaddr_in board{};
  board.sin_family = AF_INET;
  board.sin_addr.s_addr = board_ip_;
  board.sin_port = board_port_;
  if (sendto(socket_.get(), out.bytes, sizeof out.bytes, 0, reinterpret_cast<sockaddr*>(&board), sizeof board) < 0)
    logic_.note_send_error(mono_ns, errno);
}

void Core::finish_deactivate(int64_t mono_ns, bool answered) {
  if (!answered) {
    driver::Outgoing out;
    if (logic_.stop_command(mono_ns, out)) send(out, mono_ns);
  }
  logic_.set_active(false, mono_ns);
  deactivate_pending_ = false;
  Reply reply;
  reply.id = deactivate_request_;
  reply.ok = true;
  std::snprintf(reply.message, sizeof reply.message, "inactive: amplifiers off, streaming stopped");
  if (replies_.push(reply)) wake(reply_fd_.get());
}

void Core::handle_requests(int64_t mono_ns) {
  Request request;
  while (requests_.pop(request)) {
    Reply reply;
    reply.id = request.id;
    switch (request.kind) {
      case RequestKind::Enable: reply.ok = logic_.request_enable(mono_ns, reply.message, sizeof reply.message); break;
      case RequestKind::Disable: reply.ok = logic_.request_disable(mono_ns, reply.message, sizeof reply.message); break;
      case RequestKind::ResetFault:
        reply.ok = logic_.request_reset_fault(mono_ns, reply.message, sizeof reply.message);
        break;
      case RequestKind::Activate:
        logic_.set_active(true, mono_ns);
        reply.ok = true;
        std::snprintf(reply.message, sizeof reply.message, "active: streaming");
        break;
      case RequestKind::Deactivate: {
        char ignored[8];
        logic_.request_disable(mono_ns, ignored, sizeof ignored);
        if (!logic_.active()) {
          reply.ok = true;
          std::snprintf(reply.message, sizeof reply.message, "already inactive");
          break;
        }
        deactivate_request_ = request.id;
        if (logic_.has_latest() && !logic_.can_answer(logic_.latest().seq) && logic_.link_up(mono_ns)) {
          // Let the loop answer the next STATE with ENABLE clear, so that the last COMMAND
          // still answers exactly one STATE; bounded: a dead link must not hold it up.
          deactivate_pending_ = true;
          deactivate_deadline_ = mono_ns + seconds_to_ns(kDeactivateWait);
        } else {
          finish_deactivate(mono_ns, false);
        }
        continue;  // replied by finish_deactivate
      }
      case RequestKind::Stop:
        stop_.store(true);
        reply.ok = true;
        std::snprintf(reply.message, sizeof reply.message, "stopping");
        break;
      default:
        if (controller_ == nullptr) {
          std::snprintf(reply.message, sizeof reply.message, "no in-core controller in this process");
        } else {
          reply.ok = controller_->apply(request, logic_.has_latest() ? &logic_.latest() : nullptr, reply.message,
                                        sizeof reply.message);
        }
        break;
    }
    if (replies_.push(reply)) wake(reply_fd_.get());
  }
}

void Core::drain_inputs(int64_t mono_ns) {
  EffortRecord effort;
  while (efforts_.pop(effort))
    logic_.offer_effort(effort.stamp_ns, effort.effort, effort.error[0] ? effort.error : nullptr, mono_ns,
                        effort.by_arrival);
  FollowRecord follow;
  while (follows_.pop(follow)) {
    if (controller_ != nullptr) controller_->follow(follow, logic_.has_latest() ? logic_.latest().stamp_ns : 0);
  }
}

// ------------------------------------------------------------------ the loop
// One wake-up's datagrams, their samples and records: on the loop thread's stack, set up before
// the first STATE (the loop allocates nothing).
struct Core::Batch {
  mmsghdr messages[kBatch];
  iovec vectors[kBatch];
  sockaddr_in sources[kBatch];
  alignas(8) uint8_t buffers[kBatch][kDatagramBytes];
  alignas(8) uint8_t controls[kBatch][CMSG_SPACE(sizeof(timespec))];
  driver::Sample samples[kBatch];
  SampleRecord records[kBatch];
  int received = 0;     // datagrams taken
  int count = 0;        // valid STATEs among them (samples, records)
  int newest = -1;      // the STATE to answer (-1: none)
  bool waited = false;  // the batch went to the before_command rings already
  int64_t decoded_realtime_ns = 0;
};

void Core::loop() {
  begin_loop();
  Batch batch;
  while (!stop_.load(std::memory_order_relaxed)) {
    const Wake wake = await_work();
    receive(batch, wake);
    if (batch.newest >= 0) answer_newest(batch, wake);
    // Consumers get every STATE in order, after the COMMAND went out.
    push_records(batch.records, batch.count, batch.waited ? Rings::AfterCommand : Rings::All);
    end_cycle();
  }
  end_loop();
}

void Core::begin_loop() {
  pthread_setname_np(pthread_self(), "arash-core");  // for ps -L, top -H and the placement report
  refusals_ = rt::configure_this_thread(config_.thread);
  setup_done_.store(true);  // seq_cst: publishes refusals_ to thread_setup_refusals()
  housekeeping_ns_ = seconds_to_ns(config_.housekeeping_period);
  next_housekeeping_ = rt::monotonic_ns();
  // Test hook: the allocation counter of a preloaded shim (none in production: a null pointer).
  allocation_counter_ = reinterpret_cast<AllocationCounter>(dlsym(RTLD_DEFAULT, "arash_alloc_count"));
  allocations_at_start_ = allocation_counter_ != nullptr ? allocation_counter_() : 0;
  trace_.slow_ns = seconds_to_ns(config_.slow_answer_threshold);
  trace_.previous_sent_ns = 0;
  trace_.involuntary_before = involuntary_switches();
}

// Sleeps until a datagram, a request, the housekeeping time or the deactivation deadline; then
// applies the requests and inputs that came meanwhile.
Core::Wake Core::await_work() {
  const int64_t before = rt::monotonic_ns();
  int64_t timeout_ns = next_housekeeping_ - before;
  if (deactivate_pending_ && deactivate_deadline_ - before < timeout_ns) timeout_ns = deactivate_deadline_ - before;
  pollfd fds[2] = {{socket_.get(), POLLIN, 0}, {wake_fd_.get(), POLLIN, 0}};
  const int timeout_ms = timeout_ns <= 0 ? 0 : static_cast<int>((timeout_ns + 999999) / 1000000);
  const int ready = ::poll(fds, 2, timeout_ms);
  const int poll_error = ready < 0 ? errno : ((fds[0].revents | fds[1].revents) & POLLNVAL) ? EBADF : 0;
  Wake wake;
  wake.realtime_ns = rt::realtime_ns();
  wake.cpu_ns = rt::thread_cpu_ns();
  wake.mono_ns = rt::monotonic_ns();
  // A failed poll goes on as a timeout would: the socket is read without waiting below.
  if (poll_error != 0 && poll_error != EINTR) logic_.note_io_error(driver::IoCall::Poll, wake.mono_ns, poll_error);
  if ((fds[1].revents & POLLIN) && !drain_fd(wake_fd_.get()))
    logic_.note_io_error(driver::IoCall::EventFd, wake.mono_ns, errno);
  handle_requests(wake.mono_ns);
  drain_inputs(wake.mono_ns);
  return wake;
}

// Every datagram queued: tracked and recorded; the newest valid STATE is the one to answer.
void Core::receive(Batch& batch, const Wake& wake) {
  for (int i = 0; i < kBatch; ++i) {
    batch.vectors[i] = {batch.buffers[i], kDatagramBytes};
    std::memset(&batch.messages[i], 0, sizeof batch.messages[i]);
    msghdr& header = batch.messages[i].msg_hdr;
    header.msg_name = &batch.sources[i];
    header.msg_namelen = sizeof batch.sources[i];
    header.msg_iov = &batch.vectors[i];
    header.msg_iovlen = 1;
    header.msg_control = batch.controls[i];
    header.msg_controllen = sizeof batch.controls[i];
  }
  batch.received = recvmmsg(socket_.get(), batch.messages, kBatch, MSG_DONTWAIT, nullptr);
  if (batch.received < 0) {
    // EAGAIN: nothing queued (woken for a request or the housekeeping); EINTR: as nothing.
    const int error = errno;
    if (error != EAGAIN && error != EWOULDBLOCK && error != EINTR)
      logic_.note_io_error(driver::IoCall::Receive, wake.mono_ns, error);
    batch.received = 0;
  }
  batch.count = 0;
  batch.newest = -1;
  batch.waited = false;
  for (int i = 0; i < batch.received; ++i) {
    const int64_t receive_ns = kernel_receive_ns(batch.messages[i].msg_hdr, wake.realtime_ns);
    const sockaddr_in& from = batch.sources[i];
    const bool from_board = from.sin_addr.s_addr == board_ip_ && from.sin_port == board_port_;
    char source[64] = {0};
    if (!from_board) {
      char ip[INET_ADDRSTRLEN] = {0};
      inet_ntop(AF_INET, &from.sin_addr, ip, sizeof ip);
      std::snprintf(source, sizeof source, "%s:%u", ip, ntohs(from.sin_port));
    }
    driver::Sample& sample = batch.samples[batch.count];
    if (logic_.on_datagram(batch.buffers[i], batch.messages[i].msg_len, from_board, source, receive_ns, wake.mono_ns,
                           sample)) {
      SampleRecord& record = batch.records[batch.count];
      record = SampleRecord{};
      record.sample = sample;
      record.wake_ns = wake.realtime_ns;
      // A new STATE is newer than every one before it (a resync restarts the stream): the
      // last one taken is the newest.
      batch.newest = batch.count;
      ++batch.count;
    }
  }
  batch.decoded_realtime_ns = rt::realtime_ns();
}

// Decide and send: the COMMAND for the newest STATE (the external controller's answer, awaited,
// or the in-core controller's step), through the driver's safety path, onto the socket.
void Core::answer_newest(Batch& batch, const Wake& wake) {
  const driver::Sample& sample = batch.samples[batch.newest];
  SampleRecord& record = batch.records[batch.newest];
  for (int i = 0; i < batch.newest; ++i) logic_.stats().backlog_skipped.add();
  int64_t now = wake.mono_ns;
  // The virtual eye, from this STATE's measured joints alone: rendered before the wait for an
  // external controller, so that the records published first (before_command) carry it too.
  const double* added = nullptr;
  if (renderer_ != nullptr) {
    renderer_->render(sample, record.eye);
    added = record.eye.effort;
  }
  const ExternalWait external = await_external(batch, sample, now);
  exchange_peer_states(sample);
  const double* in_core = nullptr;
  if (controller_ != nullptr) {
    controller_->step(sample, record.control);
    if (record.control.commanding) in_core = record.control.effort;
  }
  // The eye's efforts ride on the commanding controller's, through the one safety path.
  const int64_t computed_realtime_ns = rt::realtime_ns();
  driver::Outgoing out;
  if (logic_.answer(sample, in_core, external.lockstep_timeout, now, out, added)) {
    send(out, now);
    record.sent_ns = rt::realtime_ns();
    // A slow answer's CPU time ends at the send (read only for a slow one: a system call).
    const bool slow = record.sent_ns - sample.receive_ns - external.waited_ns > trace_.slow_ns;
    const int64_t sent_cpu_ns = slow ? rt::thread_cpu_ns() : 0;
    record.command_kind = out.kind;
    record.command_state_seq = out.command.state_seq;
    for (int a = 0; a < 3; ++a) record.command_effort[a] = out.effort[a];
    trace_answer(batch, wake, sample, record.sent_ns, sent_cpu_ns, computed_realtime_ns, external.waited_ns);
    if (deactivate_pending_) finish_deactivate(now, true);
  }
  wakeup_us_.add_ns(wake.realtime_ns - sample.receive_ns);
}

// Waits (bounded) for the commanding external controller's answer to this STATE, when there is
// one. It computes it from this very sample: the batch goes to the publisher first. Lock-step
// waits up to lockstep_wait, then zero current; real time until external_wait after the STATE
// arrived, then the newest effort as usual (the COMMAND still beats the next tick). `now` is
// the monotonic time after the wait.
Core::ExternalWait Core::await_external(Batch& batch, const driver::Sample& sample, int64_t& now) {
  ExternalWait external;
  if (controller_ != nullptr || !logic_.awaiting_external(sample.seq, now)) return external;
  push_records(batch.records, batch.count, Rings::BeforeCommand);
  batch.waited = true;
  const int64_t wait_start = now;
  const int64_t give_up = config_.driver.lockstep
                              ? now + seconds_to_ns(config_.lockstep_wait)
                              : now + driver::external_wait_budget_ns(seconds_to_ns(config_.driver.external_wait),
                                                                      rt::realtime_ns() - sample.receive_ns);
  while (logic_.awaiting_external(sample.seq, rt::monotonic_ns()) && !stop_.load()) {
    const int64_t left = give_up - rt::monotonic_ns();
    if (left <= 0) {
      if (config_.driver.lockstep)
        external.lockstep_timeout = true;
      else
        logic_.stats().external_wait_timeouts.add();
      break;
    }
    const Wait result = wait_fd(wake_fd_.get(), static_cast<double>(left) / 1e9);
    const int64_t t = rt::monotonic_ns();
    note_wait(result, t);
    handle_requests(t);
    drain_inputs(t);
  }
  now = rt::monotonic_ns();
  external.waited_ns = now - wait_start;
  if (!config_.driver.lockstep) logic_.stats().external_waits.add();
  return external;
}

// Dual-user training: this console's state out, the other console's newest state in.
void Core::exchange_peer_states(const driver::Sample& sample) {
  if (peer_out_ != nullptr) {
    PeerState own;
    own.stamp_ns = sample.stamp_ns;
    for (int a = 0; a < 3; ++a) {
      own.position[a] = sample.position[a];
      own.velocity[a] = sample.velocity[a];
    }
    peer_out_->write(own);
  }
  if (peer_in_ != nullptr && controller_ != nullptr) {
    PeerState peer;
    const uint64_t version = peer_in_->read(peer);
    if (version != 0 && version != peer_version_) {
      peer_version_ = version;
      controller_->peer(peer);
    }
  }
}

// Beside the path: the answer's timing into the histograms, and its phases when it was slow.
void Core::trace_answer(const Batch& batch, const Wake& wake, const driver::Sample& sample, int64_t sent_ns,
                        int64_t sent_cpu_ns, int64_t computed_realtime_ns, int64_t waited_ns) {
  // the core's own time: the wait for an external controller's answer is not the core's
  const int64_t answer_ns = sent_ns - sample.receive_ns - waited_ns;
  // The core's own work on this STATE starts when the loop is awake and the STATE is in:
  // one that arrived while the loop was already awake (for a request) waited for nothing.
  const int64_t awake_ns = std::max(wake.realtime_ns, sample.receive_ns);
  receive_to_send_us_.add_ns(answer_ns);
  awake_to_send_us_.add_ns(sent_ns - awake_ns - waited_ns);
  if (answer_ns > trace_.slow_ns) {
    SlowAnswer slow;
    slow.seq = sample.seq;
    slow.batch = batch.received;
    slow.receive_ns = sample.receive_ns;
    slow.wake_ns = awake_ns;
    slow.poll_return_ns = wake.realtime_ns;
    slow.decoded_ns = batch.decoded_realtime_ns;
    slow.computed_ns = computed_realtime_ns;
    slow.sent_ns = sent_ns;
    slow.waited_ns = waited_ns;
    slow.previous_sent_ns = trace_.previous_sent_ns;
    slow.thread_cpu_ns = sent_cpu_ns - wake.cpu_ns;
    slow.involuntary_switches = involuntary_switches() - trace_.involuntary_before;
    slow_answers_.push(slow);  // full: dropped and counted
  }
  trace_.previous_sent_ns = sent_ns;
  trace_.involuntary_before = involuntary_switches();
}

// After the answer: the deactivation deadline, hello and link-loss checks, what Python reads.
void Core::end_cycle() {
  const int64_t now = rt::monotonic_ns();
  if (deactivate_pending_ && now >= deactivate_deadline_) finish_deactivate(now, false);
  if (now >= next_housekeeping_) {
    driver::Outgoing out;
    if (logic_.housekeeping(now, out)) send(out, now);
    next_housekeeping_ = now + housekeeping_ns_;
  }
  published_link_up_.store(logic_.link_up(now), std::memory_order_relaxed);
  publish_events();
  if (allocation_counter_ != nullptr)
    loop_allocations_.store(allocation_counter_() - allocations_at_start_, std::memory_order_relaxed);
}

// Amplifiers off, whatever ended the loop; callers still waiting get an answer.
void Core::end_loop() {
  driver::Outgoing out;
  const int64_t now = rt::monotonic_ns();
  if (logic_.stop_command(now, out)) send(out, now);
  publish_events();
  Reply reply;
  Request request;
  while (requests_.pop(request)) {
    reply.id = request.id;
    std::snprintf(reply.message, sizeof reply.message, "the real-time core stopped");
    replies_.push(reply);
  }
  wake(reply_fd_.get());
  running_.store(false);
}

}  // namespace arash::core
