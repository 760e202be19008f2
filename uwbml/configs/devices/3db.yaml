# 3db Access 3DB6830C (LRP PHY, non-coherent energy detection, BFSK).
id: 3db
name: 3db Access 3DB6830C
vendor: 3db Access
phy: lrp
receiver: energy_detection
modulation: BFSK
centre_freq_hz: 6.52e9            # P2/P3; thesis sec. 3.2.2 (channel 5)
alt_centre_freqs_hz: [7.0e9, 7.5e9]
pulse_bandwidth_hz: 380.0e6       # 10 dB pulse bandwidth (thesis sec. 3.2.2)
bandwidth_definition_db: 10
# BFSK: system 10-dB bandwidth 620 MHz = pulse 380 MHz + tone spacing, so tones at +-120 MHz
# (derived here from the two bandwidths of thesis sec. 3.2.2; the exact spacing is not published)
fsk_tone_offsets_hz: [-120.0e6, 120.0e6]
cir_period_ns: 1.0
cir_taps: 256
cir_taps_allowed: [256]
cir_complex: false
cir_kind: energy
cir_native_scale: 1.0e6           # arbitrary native energy unit (not dBm; P3 sec. 5.4)
toa:
  noise_threshold_multiple: 25.76     # in energy: mean + NTM * std of the noise energy; calibrated
  # 100 ns, as the DW1000 / DW3000 profiles (the 3db's own detector is not published).  With 60 ns a late
  # cluster stronger than a wall-attenuated first path 60-100 ns before it put the leading edge on the
  # cluster: 8-32 m errors in some seeds (issue 19; 3db concrete P2 line over 30 seeds: std 0.103-0.307 m
  # with 6 ranges > 1 m at 60 ns, 0.103-0.112 m and none at 100 ns, means unchanged)
  back_search_ns: 100
  min_peak_ratio: 0.0              # a threshold relative to the peak would bias NLOS ranges of the wide 3db pulse
  first_path_index: [129.0, 133.0]  # ~131 (issue 2 / P3 measurements)
  calibration_snr_db: 40.0
  noise_window: 100
link:
  tx_power_dbm: -15.1             # -41.3 dBm/MHz over 380 MHz (average PSD limit)
  noise_figure_db: 6.0
  processing_gain_db: 50.17        # pulse integration of the LRP burst; fitted to Table 3.3
  detection_snr_db: 12.0
diagnostics:
  - {name: PEAK_AMPL, quantity: peak_amp, unit: "native (not dBm)", description: "peak CIR envelope amplitude"}
  - {name: LE_AMPL, quantity: le_amp, unit: "native (not dBm)", description: "leading-edge amplitude"}
  - {name: FP_INDEX, quantity: fp_index, unit: taps, description: "leading-edge index"}
antenna_delay_mean_s: 100.0e-9
antenna_delay_spread_s: 0.15e-9
crystal_ppm: 20
timestamp_lsb_s: 1.0e-11
twr_schemes: [ss_twr]
default_twr: ss_twr
modes:
  default:
    description: "3db LRP ranging message"
    packet_s: 400.0e-6            # thesis sec. 3.2.2 ("approximately 400 us")
    tx_w: 0.0207
    rx_w: 0.0407
    idle_w: 0.0066
    source: "thesis Table 3.2 (referenced to 1.25 V)"
default_mode: default
sources:
  - "Flueratoru 2023 thesis sec. 3.2; P2; P3"
notes: >-
  The thesis quotes 28 uJ per SS-TWR; TX + RX over one 400 us packet each gives 24.6 uJ.
  The difference suggests a longer receive window than the packet; not modelled.
