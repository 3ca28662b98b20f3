# Plant node (servo_ident.nodes.plant): the simulated electro-hydraulic test stand.
#   ros2 run servo_ident plant --ros-args --params-file config/plant.yaml
# Defaults are the laboratory stand of docs/plant.md (SI units throughout). Doubles need a
# decimal point in YAML (1.0, not 1). `ros2 param describe /plant <name>` gives each
# parameter's description and range. [run time] = may change while the stand runs
# (`ros2 param set /plant mass 150.0`): the physical state carries over, no jump; all other
# parameters are read-only after start-up.
plant:
  ros__parameters:
    # --- node ------------------------------------------------------------------------------
    mode: realtime              # realtime (wall-clock timer, ZOH of the latest command) |
                                # lockstep (advance on the sample's command, publish /clock)
    loop: python                # python (a ROS timer per sample, commands from /servo/command)
                                # | compiled (one compiled loop thread running the MIAC's PID:
                                # compose plant identifier miac, config/realtime.yaml)
    drain_period: 0.01          # compiled: wall s between drains of the loop's records
    publish_decimation: 1       # [run time] compiled: joint_states / applied_command for every
                                # n-th sample (/servo/loop/records: every record, per drain)
    rt_priority: 80             # compiled: SCHED_FIFO priority of the loop thread; 0 = don't ask
    seed: 0                     # measurement-noise seed: same seed + commands = same run
    initial_position: 0.1       # start at rest here, valve centred [m], within the stroke
    command_timeout: 0.1        # [run time] watchdog: no valid command for this long (plant
                                # time, s; lockstep: plus wall time waited out in timeouts)
                                # -> valve centred, log + diagnostics WARN
    lockstep_timeout: 0.1       # [run time] lockstep: wall s to wait for a sample's command,
                                # then hold the previous one (counted)
    lockstep_wait: 10.0         # [run time] lockstep: wall s to wait at start for the
                                # joint-state subscribers and a command publisher
    lockstep_subscribers: 1     # lockstep: joint-state subscribers to wait for (2 = the
                                # identifier and the MIAC; a sample sent before a reader is
                                # matched is lost to it)
    publish_pressures: true     # [run time] publish /servo/pressure_a, /servo/pressure_b
    diagnostics_period: 0.5     # [run time] plant s between /diagnostics (realtime: and
                                # >= 1 per wall s; lockstep: on sample time only)
    health_window: 1000         # [run time] samples in the sliding window of the health level
    health_warn_fraction: 0.01  # [run time] /diagnostics WARN once late (lockstep: timed-out)
                                # or skipped samples reach this fraction of the window
    health_error_fraction: 0.1  # [run time] ... ERROR at this fraction (>= the warn fraction)
    record: ''                  # rosbag2 directory of what the plant publishes; '' = off

    # --- supply and tank (plant.md eq. 5) --------------------------------------------------
    supply_pressure: 1.0e+7     # [run time] p_S [Pa] (setpoint of the regulated supply) [1e5, 4e7]
    supply_tau: 0.0             # [run time] regulated supply time constant [s]; 0 = constant
                                # p_S (a change of supply_pressure is then a step)
    tank_pressure: 0.0          # p_T [Pa] [0, 1e6]
    pressure_floor: 0.0         # cavitation floor of the chambers [Pa], <= p_T [-1e5, 1e6]

    # --- cylinder (plant.md eq. 3) ---------------------------------------------------------
    bore: 0.04                  # piston diameter [m] -> A_A = 1.2566e-3 m^2
    rod: 0.025                  # rod diameter [m], < bore -> A_B = 7.658e-4 m^2
    stroke: 0.2                 # stroke L [m]; the piston moves in [0, L]
    dead_volume_a: 8.0e-5       # V_A0, chamber A (piston side) incl. line [m^3]
    dead_volume_b: 8.0e-5       # V_B0, chamber B (rod side) incl. line [m^3]
    bulk_modulus: 1.2e+9        # [run time] effective oil bulk modulus beta [Pa] [1e8, 2.5e9]
    leakage: 2.0e-13            # [run time] internal leakage C_Li [m^3/(s Pa)] [0, 1e-10]

    # --- load, friction, end stops (plant.md eq. 4) ----------------------------------------
    mass: 100.0                 # [run time] moving mass m [kg] [1, 1e4]
    load_force: 500.0           # [run time] F_ext [N], positive against extension
    friction_coulomb: 200.0     # [run time] F_C [N]
    friction_static: 300.0      # [run time] F_S [N], >= F_C
    stribeck_velocity: 0.01     # [run time] v_S [m/s]
    viscous_friction: 1000.0    # [run time] b [N s/m]
    friction_v_eps: 0.001       # width of the smoothed sign tanh(v / v_eps) [m/s]
    endstop_stiffness: 1.0e+8   # end-stop spring k_es [N/m]
    endstop_damping: 1.0e+5     # end-stop damper c_es [N s/m]

    # --- valve (plant.md eqs. 1-2) ---------------------------------------------------------
    rated_flow: 1.3333333333333333e-4  # Q_N per edge [m^3/s] (8 l/min) at rated_dp
    rated_dp: 5.0e+5            # dp_N per edge [Pa] (5 bar; 10 bar valve drop)
    dp_tr: 1.0e+5               # transition drop of the smoothed square root [Pa]
    spool_order: 2              # 2 = second-order spool (w_v, z_v), 1 = first order (tau_v)
    spool_wn: 376.99111843077515  # w_v [rad/s] = 2 pi 60 Hz
    spool_zeta: 0.7             # z_v
    spool_tau: 0.004            # tau_v [s] (first-order spool only)
    overlap: 0.0                # s0, spool overlap dead band (0 = zero lap) [0, 0.5]

    # --- sampled interface (plant.md "Sampled interface", "Integration") -------------------
    sample_time: 0.016          # T_s [s]: 62.5 Hz, what the processes layout holds over DDS
                                # (1 kHz: compose with config/realtime.yaml, README "Real time")
    substeps: 160               # RK4 substeps per sample (h = T_s / substeps = 0.1 ms);
                                # refused when |lambda h| of the stiffest mode > 2.5
    dac_bits: 16                # D/A over +-10 V (command +-1)
    adc_bits: 16                # A/D over +-10 V (transducers)
    position_range: 0.225       # position transducer: this travel gives 10 V [m] (6.9 um/LSB)
    position_noise: 5.0e-6      # [run time] position noise sigma [m]
    force_range: 1.0e+4         # force transducer: +-this force gives +-10 V [N] (0.3 N/LSB)
    force_noise: 5.0            # [run time] force noise sigma [N]
    pressure_range: 4.0e+7      # pressure transducers: this pressure gives 10 V [Pa]
    pressure_noise: 2.0e+4      # [run time] pressure noise sigma [Pa]
