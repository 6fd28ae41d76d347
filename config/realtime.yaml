# Where the console's processes and real-time threads run: the one CPU and priority plan that
# every process applies to itself at start, whoever starts it (a launcher, a per-node script in a
# terminal, a test). arash_dynamics.realtime_plan reads this file; docs/design/realtime.md
# ("The CPU plan") explains the layout it gives on 2 CPUs and on a bigger lab PC.

format_version: 1

realtime:
  # The CPUs the plan divides. auto: the machine's (this process's cgroup cpuset, else the online
  # CPUs), so every process plans over the same set whatever affinity it inherited; or a list,
  # e.g. [0, 1, 2, 3]; or none: no placement at all (the kernel places every thread; the
  # priorities below still apply; for experiments only: this is the pile-up of issue 21).
  # The environment variable ARASH_CPUS (auto | none | 0,1,2,3) overrides it for one process.
  cpus: auto
  # Where the board is. auto: an emulator on this host is expected when the board's host is a
  # loopback address (127.0.0.0/8, ::1, localhost): the driver's board_host for the processes
  # that talk to the board; config/driver.yaml's board_host for those that do not (controller,
  # dynamics node, recorder). local | remote: say so for every process (a lab PC wired to a real
  # board: remote). ARASH_BOARD=local|remote overrides it for one process (the launchers set it
  # for their children).
  board: auto
  # An affinity narrower than the plan, inherited from the parent. respect: it is the user's
  # taskset; the process stays there, every thread at normal scheduling, and says so. replace:
  # the parent narrowed only itself and the process takes its plan all the same (the test suite
  # keeps its own threads off the board's CPU and sets ARASH_INHERITED_AFFINITY=replace for its
  # children). The environment variable ARASH_INHERITED_AFFINITY overrides it for one process.
  inherited_affinity: respect
  # The wake-up latency from idle [us] that a process with real-time threads (emulator, driver,
  # console, training, controller; not in lock-step) asks of the kernel while it runs, through
  # PM QoS (/dev/cpu_dma_latency, as cyclictest does); null: no request. 0: an idle CPU polls
  # instead of halting. On this VM a halted vCPU woke late enough to stall an emulator alone
  # on 5-16 % of its ticks; with 0, on 0.1-0.4 % (docs/design/realtime.md, "Waking from idle").
  # The price: idle CPUs run at 100 % while the console runs. Needs root (else said, and run without).
  idle_latency_us: 0
  # SCHED_FIFO priorities (1..98; 0 = normal scheduling). The driver's core_priority and
  # dds_priority, the controller's --priority and the emulator's --priority default to these and
  # override them for one process.
  priorities:
    core: 80          # the console's real-time core thread (the whole 1 kHz path)
    dds: 60           # the driver's control-path DDS threads (servo_jf in, control stream, peer) and Fast DDS's reception threads
    loop: 50          # the controller node's native loop and its Fast DDS threads
    board_tick: 60    # the emulated board's tick thread (on a CPU of its own: it stands for separate hardware)
