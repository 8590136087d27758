# Joints 2 and 4 of the DLR light-weight robot in the vertical plane, with an unknown 5.1 kg load:
# The same robot and experiment as lwr2.yaml, its joints driven by generic CiA 402 drives (issue 13):
# standard objects only (profile generic_cia402: motor increments in 0x6064 scaled by 0x608F/0x6091, the
# output encoder in 0x60E4:01, torque per mille of 0x6076 in 0x6071), fixed TPDO1/RPDO1, no dummy mapping
# (one RPDO per joint), and no joint torque sensor: the controller estimates tau = K (theta - q) and the
# law (21) loses its torque feedback (docs/drives.md).
# the experiment of section 6 of the paper (README.md). Every number: source or "assumed".
# Frames: joint axes along z; each link points along its joint frame's x; the world x axis points
# up, so q = 0 is the outstretched (upright) configuration of the paper and gravity is along -x.
robot:
  name: dlr-lwr-joints-2-4
  gravity_m_per_s2: [-9.81, 0.0, 0.0]
  joints:
    - name: joint2
      stiffness_nm_per_rad: 1.0e4        # assumed: order of harmonic-drive joints with torque sensors
      motor_inertia_kg_m2: 4.447         # 1.737109e-4 kg m^2 rotor (iiwa7 SDF drake:rotor_inertia) * 160^2
      gear_ratio: 160                    # Ott 2008, Table A.2 (via RobotLocomotion/models iiwa_description/README.md)
      torque_limit_nm: 176               # LWR4+, CentroEPiaggio/kuka-lwr kuka_lwr.urdf.xacro
      position_limit_rad: [-2.094, 2.094]   # assumed: +-120 deg
      velocity_limit_rad_per_s: 1.9      # assumed: about 110 deg/s
      damping_nm_s_per_rad: 0.0          # the paper's model has none
      motor_friction_nm_s_per_rad: 0.0   # the paper's model has none (the friction comparisons set 20, assumed: docs/science.md)
      motor_coulomb_friction_nm: 0.0     # the paper's model has none; its dead zone is for it (the comparisons set 5, assumed)
    - name: joint4
      stiffness_nm_per_rad: 1.0e4        # assumed (as joint 2)
      motor_inertia_kg_m2: 1.817         # 7.09765e-5 kg m^2 rotor (iiwa7 SDF) * 160^2
      gear_ratio: 160                    # Ott 2008, Table A.2
      torque_limit_nm: 100               # LWR4+, CentroEPiaggio/kuka-lwr kuka_lwr.urdf.xacro
      position_limit_rad: [-2.094, 2.094]   # assumed: +-120 deg
      velocity_limit_rad_per_s: 2.2      # assumed: about 128 deg/s
      damping_nm_s_per_rad: 0.0
      motor_friction_nm_s_per_rad: 0.0
      motor_coulomb_friction_nm: 0.0
  links:
    - name: upper_arm                    # links 2-3 of the arm between joint 2 and joint 4
      joint_axis: [0.0, 0.0, 1.0]
      origin_xyz_m: [0.0, 0.0, 0.0]
      mass_kg: 5.9                       # assumed: iiwa7 links 2-3 (RobotLocomotion/models iiwa7 SDF), close relative
      com_m: [0.20, 0.0, 0.0]            # assumed: mid-segment
      inertia_kg_m2: [0.02, 0.10, 0.10, 0.0, 0.0, 0.0]   # assumed: 0.40 m tube of 5.9 kg
    - name: forearm                      # links 4-7 between joint 4 and the flange
      joint_axis: [0.0, 0.0, 1.0]
      origin_xyz_m: [0.40, 0.0, 0.0]     # joint 2 -> joint 4: 0.40 m (LWR4+ kuka_lwr.urdf.xacro)
      mass_kg: 6.6                       # assumed: iiwa7 links 4-7 (iiwa7 SDF)
      com_m: [0.18, 0.0, 0.0]            # assumed
      inertia_kg_m2: [0.02, 0.09, 0.09, 0.0, 0.0, 0.0]   # assumed
  flange_xyz_m: [0.468, 0.0, 0.0]        # 0.39 m joint 4 -> joint 6 (LWR4+ urdf) + 0.078 m to the flange (assumed)

load:                                    # the paper's unknown load: a 5.1 kg dumbbell at the flange
  mass_kg: 5.1                           # paper, section 6
  com_m: [0.05, 0.0, 0.0]                # assumed: 5 cm beyond the flange
  inertia_kg_m2: [0.051, 0.002, 0.051, 0.0, 0.0, 0.0]   # assumed: two 2.55 kg masses 0.1 m either side of the bar
  unknown_parameters: [m, mc_x, mc_y, I_zz]   # the paper's [m_l, n_x, n_y, C_l] (about joint 4, joint-4 frame)

sensors:
  link_encoder_resolution_rad: 1.745e-4  # 0.01 deg, DLR LWR link-side position sensor
  motor_encoder_resolution_rad: 9.59e-6  # assumed: 4096 counts per motor turn / gear 160
  torque_resolution_nm: 0.01             # the PDO's unit (docs/protocol.md); assumed finer than the sensor noise
  link_encoder_noise_rad: 0.0            # quantisation only (assumed)
  motor_encoder_noise_rad: 0.0           # quantisation only (assumed)
  torque_noise_nm: 0.02                  # assumed: strain-gauge joint torque sensor
  torque_rate_filter_hz: 200.0           # assumed: the drive low-passes the differentiated torque
  seed: 1

physics:
  engine: pinocchio                      # or mujoco: the same model in MuJoCo (firmware_sim/physics)
  substeps: 2                            # RK4 at 0.5 ms; see firmware_sim/physics/plant.py
  coulomb_smoothing_rad_per_s: 0.01      # assumed: F_c tanh(w / 0.01 rad/s), full friction above 1 deg/s at the link
  disturbance: {bias_nm: [], amplitude_nm: [], frequency_hz: []}   # motor-side torque disturbance: none in the paper's experiment

control:
  period_s: 0.001                        # 1 kHz, the DLR LWR's joint control rate (assumed for this loop)
  kp: [2.0, 2.0]                         # paper: K_p = 2 I
  eps_kd_s: [0.0132, 0.0187]             # paper: epsilon K_d = diag(0.0132, 0.0187)
  lambda_per_s: [12.0, 12.0]             # paper: Lambda = 12 I
  ka_published: &ka [0.004, 0.0004, 0.0002, 0.0002]   # paper: K_a, units not stated
  ka_reading: per_sample                 # p_hat[k+1] = p_hat[k] - K_a Y2^T s[k]: K_a / T = 1000 x the SI reading at 1 kHz (docs/science.md); continuous_si: the published numbers in SI
  ka_scale: 1.0                          # a multiplier for sensitivity studies (hilbridge ka-scan, configs/studies/ka.yaml)
  baseline_ks: rigid                     # baseline (16) K_s = (M + J) Lambda; paper: (M + (I+K_p)^-1 J) Lambda, the equal-gain comparison
  dead_zone_c0_rad2_per_s2: 3.8e-3       # the p99 of ||s||^2 tracking with the exact model (summary.json dead_zone; docs/science.md)
  velocity_filter_hz: 200.0              # assumed: low-pass on the link velocity estimate

trajectory:
  period_s: 10.0                         # assumed: the paper's figures are not in the extracted text
  harmonics_max: 5
  amplitude_rad: [3.0, 3.0]              # an upper bound only: each draw is scaled to the largest that fits the limits
  center_rad: [0.6, 0.8]
  seed: 7
  candidates: 48                         # the most exciting of 48 seeded draws (hilbridge/trajectory.py; summary.json excitation)
  excitation_weights: *ka                # ... by lambda_min(K_a^1/2 W K_a^1/2), the slowest rate of the adaptation (27)

experiment:
  periods: 3                             # the demo finishes in under two minutes through the bus
  laws: [baseline, nonadaptive, adaptive]
  comparison_viscous_friction_nm_s_per_rad: 20.0   # assumed: the comparisons' unmodelled motor friction (docs/science.md)
  comparison_coulomb_friction_nm: 5.0              # assumed: 3-5 % of the torque limits

bus:
  interface: virtual
  channel: hilbridge
  bitrate_bit_per_s: 1000000
  clock: lockstep
  drive_profile: generic_cia402
  pdo:
    shared_rpdo: false
