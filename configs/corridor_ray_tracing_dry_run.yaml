# The mapping paper's ray-tracing evaluation (sec. VI-B) as a dry run: the Tampere corridor
# scanned over the full circle, -180..170 deg in 10 deg steps ("a wider angular scanning range
# from -180 to 180 deg in order to seek for the maximum mapping performance"), where the
# RF measurements (corridor_dry_run.yaml, corridor_paper.yaml) are limited to -50..50 deg.
# 11 locations 1 m apart (the paper's ray tracing has 31); 396 captures, about 4 min.
#
# Three settings differ from the -50..50 deg runs, each for a reason this scan brings:
#   * the side walls are 1.0 m from the cart and their specular returns (at +-90 deg) are
#     the strongest in the scene, so the detection blind zone is cut from 1.5 m to 0.9 m
#     (the direct TX-RX coupling's range main lobe ends at 0.79 m);
#   * those returns are 30 dB above everything else: lambda relative to the strongest
#     (ista_lambda_policy: relative, the paper's 0.08) would keep only returns within 22 dB,
#     the two side walls; the default policy sets lambda from the measured noise instead;
#   * the world is ray traced (simulation.channel: raytrace, Sionna RT, as the paper's
#     evaluation used a ray tracer) with 4 bounces of any kind (the paper's allows 6), so
#     floor, ceiling, diffuse and multi-bounce returns between the parallel walls are in the
#     captures.
# Resource strings are the lab's; a dry run replaces every instrument with its simulator.
kind: monostatic
name: corridor-ray-tracing-dry-run
description: Tampere corridor, left to right, full-circle scan as in the paper's ray tracing (VI-B)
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
    limits_deg: [0.0, 360.0]         # the full circle: -180..170 deg is 0..350 deg
    mount_offset_deg: 180.0          # rotator azimuth 180 = cart forward (GS-232B has no negatives)
    slew_deg_s: 6.0
  rotator_rx:
    driver: gs232b
    port: /dev/ttyUSB1
    limits_deg: [0.0, 360.0]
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
  scan: {start_deg: -180.0, stop_deg: 170.0, step_deg: 10.0}
  relocation_s: 20.0
processing:
  max_range_m: 30.0
  range_cells: 391
  angle_cells: 360                # 1 deg cells around the circle (the angle axis is circular)
  min_range_m: 0.9
simulation:
  noise_figure_db: 8.0
  seed: 7
  max_reflection_order: 4
  channel: raytrace
