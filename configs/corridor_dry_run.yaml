# Monostatic mapping dry run in the Tampere corridor (papers/mmwave-mobile-sensing-and-mapping.txt).
# Sized for a quick dry run: 11 cart locations 1 m apart, 21 scan directions 5 deg apart.
# Resource strings are the lab's; a dry run replaces every instrument with its simulator.
kind: monostatic
name: corridor-dry-run
description: Tampere corridor, left to right, reduced size for a dry run with processing
scenario: tampere_corridor
carrier_hz: 28.0e9
antenna_separation_m: 0.6          # TX-RX horn separation d_ant [V-D]
horn_gain_dbi: 20.0                # PE9851A-20 [V-D]
horn_beamwidth_deg: 17.0
instruments:
  vst:
    resource: PXI1Slot2
    if_hz: 3.5e9
    max_power_dbm: 10.0
    tx_power_dbm: 0.0
    rx_reference_level_dbm: -20.0
  lo_tx:
    resource: TCPIP::192.168.10.21::5025::SOCKET
    frequency_hz: 24.5e9             # 28 GHz - 3.5 GHz IF, low-side LO
    power_dbm: 13.0
    max_power_dbm: 16.0
  lo_rx:
    resource: TCPIP::192.168.10.22::5025::SOCKET
    frequency_hz: 24.5e9
    power_dbm: 13.0
    max_power_dbm: 16.0
  rotator_tx:
    driver: gs232b
    port: /dev/ttyUSB0
    limits_deg: [90.0, 270.0]        # soft limits around the scan sector
    mount_offset_deg: 180.0          # rotator azimuth 180 = cart forward (GS-232B has no negatives)
    slew_deg_s: 6.0
  rotator_rx:
    driver: gs232b
    port: /dev/ttyUSB1
    limits_deg: [90.0, 270.0]
    mount_offset_deg: 180.0
    slew_deg_s: 6.0
waveform:
  bandwidth_hz: 400.0e6
  scs_khz: 120
  n_active: 3168
  fft_size: 4096
  n_symbols: 28
  modulation: qpsk
  seed: 1
plan:
  locations: {start_m: [26.0, 1.0], step_m: [1.0, 0.0], count: 11}
  heading_deg: 0.0
  scan: {start_deg: -50.0, stop_deg: 50.0, step_deg: 5.0}
  relocation_s: 20.0
processing:
  max_range_m: 30.0
  range_cells: 391
  angle_cells: 221
  ista_lambda: 0.08
simulation:
  noise_figure_db: 8.0
  seed: 7
  # the 3-D ray-traced world (Sionna RT): the rehearsal sees floor, ceiling and diffuse returns
  # at every bounce; a dry run's wall time is set by the instruments, not the channel
  channel: raytrace
