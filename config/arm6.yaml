# A 6-joint arm of DIFFERENT elastic joints: the paper's joint (joint1) and five scaled from
# it, as the joints of an arm get lighter from the base to the wrist. Every per-joint list
# has one entry per joint name; sections and values not given here take the defaults of
# config/hilc.yaml's parameters (the same declarations).
#
# How the joints are derived from the paper's test bed (../shared/SCENARIO.md), per joint
# j = 1..6 (scales, not measured robots):
#   jm x [1, 1, 0.6, 0.35, 0.25, 0.2]          motor inertia (smaller motors to the wrist)
#   jl x [1, 0.8, 0.45, 0.2, 0.1, 0.06]         load inertia
#   kj x [1, 0.9, 0.55, 0.3, 0.18, 0.12]        joint stiffness (smaller harmonic drives)
#   dj = 47 sqrt(kj/kj1 * jl/jl1)               the paper's damping ratio of the spring kept
#   gear_ratio 80 for joints 1-3, 100 for 4-6
#   => anti-resonance 10.7, 11.4, 11.9, 13.2, 14.4, 15.2 Hz; resonance 17.3-18.8 Hz
#   feedback: kp kept, kv and ki x J/J1 with J = jm + jl/N^2 (the motor-side inertia), so
#   that C(s) puts every joint's rigid-body loop at the same bandwidth
#   friction fc, fs, sigma0, dm and the motor disturbance x the motor scale (jm);
#   spring rig stiffness and peak x the load scale (jl); transmission error amplitude
#   kept, its phase varied
# Encoder noise stays off: its generator draws for all joints at once, so a joint's noise
# would depend on the number of joints and no joint could equal its one-joint run.

/**:
  ros__parameters:
    joint_names: [joint1, joint2, joint3, joint4, joint5, joint6]
    dt: 0.001
    trajectory:
      duration: 4.3
      move_starts: [0.30, 2.40]
      move_distances: [0.8, -0.8]
      max_velocity: 0.5
      max_acceleration: 5.0
      max_jerk: 100.0
      max_snap: 2000.0
    model:                             # nominal model = the true plant below (accurate case)
      gear_ratio: [80.0, 80.0, 80.0, 100.0, 100.0, 100.0]
      jm: [5.313e-4, 5.313e-4, 3.1878e-4, 1.85955e-4, 1.32825e-4, 1.0626e-4]
      jl: [6.8, 5.44, 3.06, 1.36, 0.68, 0.408]
      kj: [3.1e+4, 2.79e+4, 1.705e+4, 9300.0, 5580.0, 3720.0]
      dj: [47.0, 39.88, 23.38, 11.51, 6.306, 3.988]
      dm: [1.114e-3, 1.114e-3, 6.684e-4, 3.899e-4, 2.785e-4, 2.228e-4]
      dl: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    feedback:
      kp: [30.0, 30.0, 30.0, 30.0, 30.0, 30.0]
      kv: [0.3, 0.26, 0.15, 0.0606, 0.0378, 0.02768]
      ki: [1.0, 0.8667, 0.5, 0.202, 0.126, 0.09227]
      torque_limit: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]

joint_sim:
  ros__parameters:
    mode: lockstep
    seed: 0
    substeps: 4
    lockstep_subscribers: 1
    torque_limit: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
    plant:                             # the true plant: the nominal model above
      gear_ratio: [80.0, 80.0, 80.0, 100.0, 100.0, 100.0]
      jm: [5.313e-4, 5.313e-4, 3.1878e-4, 1.85955e-4, 1.32825e-4, 1.0626e-4]
      jl: [6.8, 5.44, 3.06, 1.36, 0.68, 0.408]
      kj: [3.1e+4, 2.79e+4, 1.705e+4, 9300.0, 5580.0, 3720.0]
      dj: [47.0, 39.88, 23.38, 11.51, 6.306, 3.988]
      dm: [1.114e-3, 1.114e-3, 6.684e-4, 3.899e-4, 2.785e-4, 2.228e-4]
      dl: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    friction:
      enabled: true
      fc: [0.1004, 0.1004, 0.06024, 0.03514, 0.0251, 0.02008]
      fs: [0.1075, 0.1075, 0.0645, 0.03762, 0.02687, 0.0215]
      vs: [3.951, 3.951, 3.951, 3.951, 3.951, 3.951]
      sigma0: [40.0, 40.0, 24.0, 14.0, 10.0, 8.0]
      sigma1: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    transmission_error:
      enabled: true
      amplitude: [7.0e-5, 7.0e-5, 7.0e-5, 7.0e-5, 7.0e-5, 7.0e-5]
      phase: [0.0, 0.4, 0.8, 1.2, 1.6, 2.0]
    motor_disturbance:
      enabled: true
      amplitude: [0.2, 0.2, 0.12, 0.07, 0.05, 0.04]
      frequency: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      start_time: [3.0, 3.0, 3.0, 3.0, 3.0, 3.0]
    spring_rig:
      enabled: true
      contact_angle: [0.5557, 0.5557, 0.5557, 0.5557, 0.5557, 0.5557]
      stiffness: [81.85, 65.48, 36.83, 16.37, 8.185, 4.911]
      peak_torque: [20.0, 16.0, 9.0, 4.0, 2.0, 1.2]
    noise:
      enabled: false
    encoders:
      motor_counts_per_rev: [20000, 20000, 20000, 20000, 20000, 20000]
      load_counts_per_rev: [144000, 144000, 144000, 144000, 144000, 144000]

controller:
  ros__parameters:
    mode: lockstep

recorder:
  ros__parameters:
    output_dir: runs/arm6/bags
    record_ground_truth: true

learner:
  ros__parameters:
    state_dir: runs/arm6/learner
    ilc:
      setting: refilc_l+trqilc_l
      q_cutoff_hz: 30.0
      q_order: 4
      start_ramp: 0.2
      gain_scope: joint                # each joint's gains from its own e_p; trial (eq. 32's sum
                                       # over the joints) would couple the joints' learning
      gain_rule: paper                 # theorem1's floor is one number for the whole arm, today
                                       # designed on joint1 alone (ilc._robust_design calls
                                       # robust_q for joint 0): it would couple the joints too
