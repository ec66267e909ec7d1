# hilc default configuration: the paper's single-joint indirect-drive experiment
# (../shared/SCENARIO.md). ROS 2 parameter-file layout: `/**` applies to every node, then
# each node's own section. Per-joint values are lists with one entry per joint name.
# Sources: [P] published, [M] measured from the paper's figures, [E] our estimate.

/**:
  ros__parameters:
    joint_names: [joint1]
    dt: 0.001                 # s, 1 kHz ZOH [P]
    trajectory:                        # desired load trajectory (Fig. 4), fourth-order profiles
      duration: 4.3                    # s, trial length [M]
      move_starts: [0.30, 2.40]        # s [M]
      move_distances: [0.8, -0.8]      # rad, load side [M]
      max_velocity: 0.5                # rad/s [M]
      max_acceleration: 5.0            # rad/s^2 [E]
      max_jerk: 100.0                  # rad/s^3 [E]
      max_snap: 2000.0                 # rad/s^4 [E]
      source: planner                  # planner (the moves above) | csv (csv_path)
      csv_path: ""                     # source csv: one column per joint [rad], optional header
                                       # (joint names, a t column [s]: resampled at dt)
      pre_actuation: refuse            # a trajectory not at rest at t = 0: refuse | lead_in
    model:                             # nominal model of eqs. 34-40 used by F1, F2, L_r, L_u
      gear_ratio: [80.0]               # [P]
      jm: [5.313e-4]                   # kg m^2 [P]
      jl: [6.8]                        # kg m^2 [P]
      kj: [3.1e+4]                     # N m/rad [P]
      dj: [47.0]                       # N m s/rad [P]
      dm: [1.114e-3]                   # N m s/rad, = LuGre sigma2, counted once [E]
      dl: [0.0]                        # N m s/rad [E]
    model_lti:                         # or P̂mu, P̂lu as transfer functions (all joints alike),
      continuous: true                 # used when pmu_num is given: pmu_num, pmu_den, plu_num,
                                       # plu_den [..], descending powers of s (true: ZOH at dt)
                                       # or of z (docs/TUTORIAL.md; ROS refuses empty lists)
    feedback:                          # C(s) = (kv + ki/s)(s + kp) on qmd_bar - qm [P]
      kp: [30.0]                       # 1/s
      kv: [0.3]                        # N m s/rad
      ki: [1.0]                        # N m/rad
      form: cascade                    # cascade (kp, kv, ki) | lti: num: [..], den: [..] (all
                                       # joints alike), descending powers of z (or of s)
      continuous: false                # form lti: num/den in s, discretized by method at dt
      method: tustin                   # tustin | zoh | foh | backward_diff | euler | bilinear
    interface: sim                     # sim: joint_sim makes the trials | drive: a ros2_control
                                       # drive, mapped below (run_trials/experiment --mode drive)
    drive:                             # a robot's drive (docs/ROBOT.md); these fit the emulated
      state_topic: /joint_states       # robot (joint_sim's emulated_robot): joint_state_broadcaster
      load_topic: ""                   # load angles on another topic ("": the state topic)
      motor_names: [joint1_motor]      # per joint: the JointState name fed back
      load_names: [joint1]             # per joint: the name recorded (never fed back)
      motor_field: position            # position | velocity | effort
      load_field: position
      motor_scale: [1.0]               # rad per drive unit (negative: opposite sign)
      load_scale: [1.0]
      motor_offset: [0.0]              # rad: where hilc's 0 is (the trajectory starts at 0)
      load_offset: [0.0]
      effort_source: reported          # reported (motor name's effort) | commanded
      effort_scale: [1.0]              # N m per drive unit
      command_topic: /effort_controller/commands
      command_joints: [joint1_motor]   # the effort controller's joints, in its order
      command_scale: [1.0]             # drive units per N m
      command_controller: effort_controller  # its 'joints' parameter is checked ('' : not)
      command_delay: 1                 # samples: ros2_control applies a command from k+1
      reliable: true                   # RELIABLE readers (ros2_control's SystemDefaultsQoS)
      watchdog_timeout: 0.05           # s without a drive sample: watchdog. The emulated robot
                                       # on this non-real-time host is late by up to ~10 ms at
                                       # times; a real robot on a real-time kernel: 0.0025
      rate_tolerance: 0.01             # the drive's rate may differ from 1/dt by 1 %

joint_sim:
  ros__parameters:
    mode: lockstep                     # lockstep | realtime
    seed: 0                            # noise generator seed
    substeps: 4                        # ETD2 substeps per 1 ms sample (error < 1 % of a count)
    invalid_torque_policy: hold        # hold | zero, on NaN/inf/wrong-length commands
    lockstep_timeout: 5.0              # s of wall time without an answer: abort the trial
    lockstep_resend: 1.0               # s without an answer: publish the motor sample again
    lockstep_subscribers: 1            # readers matched before a lockstep start (2 with a recorder)
    lockstep_max_speed: 0.0            # lockstep pace cap, x real time (0: as fast as answered)
    torque_limit: [5.0]                # N m, |u| <= limit [E]
    realtime:                          # realtime mode only (docs/REALTIME.md); cpus: [..] pins
      priority: 0                      # SCHED_FIFO 1-99 of the whole process; 0: ordinary
      lock_memory: true                # mlockall where permitted
      gc_off: true                     # no garbage collection during a trial
    plant:                             # the TRUE plant of eqs. 34-40 (the /** model is nominal)
      gear_ratio: [80.0]               # [P]
      jm: [5.313e-4]                   # kg m^2 [P]
      jl: [6.8]                        # kg m^2 [P]
      kj: [3.1e+4]                     # N m/rad [P]
      dj: [47.0]                       # N m s/rad [P]
      dm: [1.114e-3]                   # N m s/rad = LuGre sigma2, counted once here [E]
      dl: [0.0]                        # N m s/rad [E]
    friction:                          # LuGre, motor side, no sigma2 term (it is dm) [P]
      enabled: true
      fc: [0.1004]                     # N m
      fs: [0.1075]                     # N m
      vs: [3.951]                      # rad/s
      sigma0: [40.0]                   # N m/rad
      sigma1: [0.0]                    # N m s/rad
    transmission_error:                # theta_t = A sin(2 theta_m + phi)
      enabled: true
      amplitude: [7.0e-5]              # rad, load side [E]
      phase: [0.0]                     # rad; 0 gives theta_t(0) = 0 at rest [E]
    motor_disturbance:                 # d_fm = a sin(2 pi f (t - t0)), t >= t0 [P]
      enabled: true
      amplitude: [0.2]                 # N m
      frequency: [1.0]                 # Hz
      start_time: [3.0]                # s
    spring_rig:                        # d_fl = -min(k (theta_l - c), peak) beyond contact [E]
      enabled: true
      contact_angle: [0.5557]          # rad = 0.8 - 14 deg
      stiffness: [81.85]               # N m/rad = 20 N m / 14 deg
      peak_torque: [20.0]              # N m
    noise:                             # white encoder noise before quantization
      enabled: false
      motor_std: [1.5e-4]              # rad (about half a count) [E]
      load_std: [2.2e-5]               # rad (about half a count) [E]
    encoders:                          # [P]
      motor_counts_per_rev: [20000]
      load_counts_per_rev: [144000]

experiment:                            # the main job (hilc_ros.experiment), not a node
  ros__parameters:
    iterations: 10                     # learning iterations after the initial run [P]
    settings: [refilc_l, refilc_l+trqilc_m, refilc_l+trqilc_l]
    trial_timeout: 120.0               # s of wall time per trial through ROS
    model_error:                       # the 15 % case: nominal = true x (1 + s m) [E]
      magnitude: 0.15                  # [P]
      jm: 1.0                          # signs chosen a priori: the nominal's anti-resonance
      jl: 1.0                          # and resonance 15 % below the plant's (the paper
      kj: -1.0                         # does not say; an error scaling every parameter
      dj: -1.0                         # alike moves no resonance). --sweep runs all 64.
      dm: 1.0
      dl: 1.0

identification:                        # the identification trial and fit (identify), not a node
  ros__parameters:
    excitation:                        # odd random-phase multisine r = tau_ff on a motor speed ramp
      period: 2.0                      # s, T_p: a whole number of seconds keeps d_fm (1 Hz) on a bin
      periods: 7                       # measured periods, averaged
      lead_in: 4.0                     # s before the first measured period (ramp-up, d_fm onset at 3 s)
      stop: 2.0                        # s after the last one (fade-out, deceleration to rest)
      band: [0.5, 60.0]                # Hz, excited odd lines: anti-resonance 10.7, resonance 18.6
      rms_torque: 0.35                 # N m, RMS of the flat part of the spectrum
      boost_corner: 6.0                # Hz, amplitudes x corner/f below (|S| ~ 1e-3 at 0.5 Hz)
      rolloff_corner: 40.0             # Hz, amplitudes / sqrt(1 + (f/corner)^2) above
      detection_every: 4               # one unexcited detection line per 4 candidate lines
      min_motor_velocity: 10.0         # rad/s, rounded up to 11.0 (transmission error on an odd line)
      direction: -1                    # ramp sign: -1 moves the load away from the spring rig
      disturbance_lines: [1.0]         # Hz, known disturbance lines left out (d_fm)
      fade: 0.5                        # s, raised-cosine fade of r
      accel: 1.0                       # s, raised-cosine acceleration of the ramp
      max_peak: 4.0                    # N m, bound on |r| (inside the 5 N m limit even open loop)
      crest_iterations: 200            # crest-factor optimization by iterated clipping
      seed: 0                          # random phases
    safety:                            # checked on the prediction (/** model) and on the recording
      load_min: -4.0                   # rad, lowest load angle allowed (the ramp travels -2.54 rad)
      load_max: 0.5                    # rad, highest (joint_sim's spring rig engages at 0.5557)
      prior_friction: 0.1              # N m, Coulomb torque assumed in the prediction
    fit:
      covariance: scaled               # scaled | hc3
      fit_dl: false                    # dl stays 0 (collinear with dj and dm)
      general: true                    # also the general LTI fit (structure check)
      smoothing: 3                     # detection lines averaged on each side (7 of 14)

controller:
  ros__parameters:
    mode: lockstep                     # lockstep (answer each sample) | realtime (1 kHz loop)
    watchdog_timeout: 0.05             # s without an encoder sample: zero torque, once
    watchdog_torque: zero              # a drive's watchdog: zero | last (the last command)
    homing:                            # a drive: the planned move to each trial's start
      max_velocity: 0.5                # rad/s, load side (the trajectory's bound)
      max_acceleration: 2.0            # rad/s^2
      max_jerk: 50.0                   # rad/s^3
      max_snap: 1000.0                 # rad/s^4
      motor_tolerance: 3.2e-4          # rad: one motor encoder count (2 pi / 20000) [P]
      load_tolerance: 4.4e-5           # rad: one load encoder count (2 pi / 144000) [P]
      hold_time: 0.2                   # s within both tolerances: settled
      timeout: 20.0                    # s from the request to settled, else the trial fails
    safety:                            # abort a trial, hold; nothing learned from it (0: off)
      max_motor_error: 0.0             # rad, |qmd_bar - q_m|
      max_load_error: 0.0              # rad, |q_ld - q_l| (watched, never fed back)
    realtime_duration: 0.0             # s, realtime mode only; 0 = run until shutdown
    realtime:                          # realtime mode only (docs/REALTIME.md); cpus: [..] pins
      priority: 0                      # SCHED_FIFO 1-99 of the whole process; 0: ordinary
      lock_memory: true                # mlockall where permitted
      gc_off: true                     # no garbage collection from sample 0 to the last

recorder:
  ros__parameters:
    output_dir: runs/latest/bags       # one bag per trial: <output_dir>/trial_<id:03d>
    record_ground_truth: true          # also /joint_sim/ground_truth (simulation only)
    completion_timeout: 10.0           # s after trial_done to wait for missing samples

learner:
  ros__parameters:
    state_dir: runs/latest/learner     # persisted state: a restarted learner continues from it
    metrics_file: ""                   # JSON lines per update ("" = <state_dir>/metrics.jsonl)
    bag_dir: runs/latest/bags          # learns only from bags under it (the recorder's output_dir)
    gaps:                              # missing samples a bag may have and still be learned from
      max_run: 3                       # longest run of consecutive missing samples repaired
      max_fraction: 0.01               # largest share of a signal's samples repaired
    ilc:                               # the nominal model of F1, F2, L_r, L_u is the /** model
      setting: refilc_l+trqilc_l       # none, refilc_l|m, trqilc_l|m, refilc_l+trqilc_l|m
      q_cutoff_hz: 30.0                # Hz, Q_r = Q_u = Q1(z^-1) Q1(z) [P]
      q_order: 4                       # Butterworth order of Q1 (must outpace P̂u^-1)
                                       # or q_sos: [b0, b1, b2, a0, a1, a2, ...]: your own Q1
      rolloff: error                   # a Q slower than the inverses' growth: error | warn
      start_ramp: 0.2                  # s, raised-cosine ramp of the updates, before the 1st move
      extension: 600                   # held samples past the trial's end for the filters
      gain_scope: trial                # trial (one gain from all joints, eq. 32) | joint
                                       # trial couples the joints: each joint's gains follow
                                       # every joint's error, so a joint does not end as in
                                       # its own one-joint run; joint: each learns as alone
      gain_rule: theorem1              # paper | theorem1 | floored | fixed (docs/ROBUSTNESS.md)
      gain_floor: 0.5                  # gamma_u floor of the floored rule, gamma_u of the fixed one
      uncertainty: 0.15                # declared +- relative uncertainty of the model's dynamic parameters
      q_design: fixed                  # fixed (q_cutoff_hz) | robust (highest cutoff meeting Theorem 1)
      monitor: freeze                  # divergence monitor: freeze | fallback (narrow Q_r) | off
      monitor_window: 3                # trials of rising load RMS ...
      monitor_growth: 1.3              # ... ending this many times above the best trial's
      max_reference_change: 0.0        # rad: bound on qmd_bar's change per trial (0: none)
      max_torque_change: 0.0           # N m: bound on tau_ff's change per trial (0: none)
