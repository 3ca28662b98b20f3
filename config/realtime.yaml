# The 1 kHz layout (README "Real time"): plant, identifier and MIAC in one process, the plant's
# compiled loop running the MIAC's PID law at absolute deadlines.
#   ros2 run servo_ident compose plant identifier miac --ros-args \
#       --params-file config/realtime.yaml
# Every parameter not set here has its declared default (`ros2 param describe`; the values of
# config/{plant,identifier,miac}.yaml but their 62.5 Hz sample_time). Sample -> PID step -> command happens in the loop thread; every
# drain_period the plant takes the loop's records, the identifier learns from each of them,
# the MIAC's supervisor redesigns on the newest estimate (every redesign_decimation-th
# sample), and the new gains reach the loop at its next cycle.
plant:
  ros__parameters:
    mode: realtime
    loop: compiled              # the compiled loop, with the MIAC attached
    sample_time: 0.001          # 1 kHz
    substeps: 10                # RK4 step 0.1 ms
    drain_period: 0.01          # records taken (identifier, redesign, topics) every 10 ms
    publish_decimation: 1       # every sample on /servo/joint_states and applied_command
    rt_priority: 80             # SCHED_FIFO 80 for the loop thread when permitted
    publish_pressures: false    # the compiled loop reads position and force only
    diagnostics_period: 0.5     # [wall s] plant /diagnostics at 2 Hz
identifier:
  ros__parameters:
    order: 3
    method: awrls
    sample_time: 0.001
    publish_decimation: 10      # /servo/ident/* at 100 Hz (the MIAC here takes every estimate)
miac:
  ros__parameters:
    sync: realtime              # the compiled loop runs in real time
    sample_time: 0.001
    publish_decimation: 10      # command, reference, gains, state at 100 Hz (loop/records:
                                # every record)
    redesign_decimation: 10     # the supervisor at 100 Hz on the newest estimate (~0.4 ms a
                                # redesign: every sample would take ~40 % of a core)
    trust_cycles: 10            # 10 healthy redesigns = 0.1 s, as 100 cycles at 1 kHz
    diagnostics_period: 0.5
