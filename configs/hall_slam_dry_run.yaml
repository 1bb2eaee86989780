# Bistatic angle-SLAM dry run in the empty hall (papers/angle-based-slam-5g-mmwave.txt, scenario 1).
# One UE track of 10 grid points 0.8 m apart through the UE active zone, the four orientation
# pairs of Table I, one 64-SSB exhaustive beam-pair sweep per orientation pair.
# Orientation angles are the paper's alpha: a beam at dictionary angle theta (eq. 7) points at
# global azimuth theta + alpha.
kind: bistatic_ssb
name: hall-slam-dry-run
description: Empty hall, one UE track, Table I orientations
scenario: empty_hall
carrier_hz: 28.0e9
instruments:
  bs_usrp:
    args: type=x300,addr=192.168.40.2
    if_hz: 2.8e9
    clock_source: external          # White Rabbit 10 MHz + PPS [III-A]
    time_source: external
    tx_gain_db: 21.0                # full scale 9.5 dBm: room for the SSB's 8.6 dB I/Q crest factor
    max_power_dbm: 10.0
  ue_usrp:
    args: type=x300,addr=192.168.40.3
    if_hz: 2.8e9
    clock_source: external
    time_source: external
    rx_gain_db: 25.0
    max_power_dbm: 10.0
  bs_array:
    bridge: ftdi://ftdi:232h:BS0001/1
    gpio: {beam_bits: [0, 1, 2], tx_rx: 3, latch: 4}
  ue_array:
    bridge: ftdi://ftdi:232h:UE0001/1
    gpio: {beam_bits: [0, 1, 2], tx_rx: 3, latch: 4}
  bs_rotator:
    driver: gs232b
    port: /dev/ttyUSB0
    limits_deg: [0.0, 450.0]         # Table I orientations 0..225 deg fit without wrap
    mount_offset_deg: 90.0           # orientation alpha (Table I) = rotator azimuth - 90
    slew_deg_s: 6.0
  ue_rotator:
    driver: rotctld                  # the UE's positioner behind Hamlib's rotctld on the UE laptop
    port: socket://192.168.40.10:4533
    limits_deg: [-180.0, 360.0]
    slew_deg_s: 20.0
waveform:
  bandwidth_hz: 160.0e6
  scs_khz: 120
  fft_size: 1024
  n_id_cell: 1
  burst_pattern: paper
  guard_samples: 40                # > 300 ns array switching time at 122.88 MS/s
  frames_per_capture: 1
  tx_power_dbm: 0.0
plan:
  bs_position_m: [5.667, 6.290]
  ue_tracks:
    - name: a
      points_m: [[1.667, 3.090], [2.467, 3.090], [3.267, 3.090], [4.067, 3.090], [4.867, 3.090],
                 [5.667, 3.090], [6.467, 3.090], [7.267, 3.090], [8.067, 3.090], [8.867, 3.090]]
  orientations:                     # Table I
    - {ue_deg: 0.0, bs_deg: 0.0}
    - {ue_deg: 90.0, bs_deg: 90.0}
    - {ue_deg: 180.0, bs_deg: 153.4, points: [1, 25]}
    - {ue_deg: 180.0, bs_deg: 180.0, points: [26, 50]}
    - {ue_deg: -45.0, bs_deg: 135.0, points: [1, 25]}
    - {ue_deg: 45.0, bs_deg: 225.0, points: [26, 50]}
  relocation_s: 10.0
processing:                         # BP-SLAM of scenario 1 [V-A1], but for births:
  n_particles: 100000
  driving_noise_var: 0.0711
  p_detect: 0.95
  p_survive: 0.999
  mu_false: 0.1
  # mu_new and the unreliability threshold are the paper's scenario-2 values [V-B1], for rooms
  # whose walls come into view along the track (the scene suite is built on this config);
  # scenario 1's 1e-6 / 1e-4 let no feature be born after the first three steps
  mu_new: 1.0e-2
  detection_threshold: 0.5
  unreliability_threshold: 1.0e-2
  angle_method: fit                 # sub-beam angles (beam-pattern fit); "dictionary": Alg. 1
  heading_change_probability: 0.5   # UE may leave a grid point in any direction
simulation:
  noise_figure_db: 7.0
  seed: 11
  channel: raytrace               # 3-D ray-traced world (sims.raytrace): floor, ceiling, ITU walls
