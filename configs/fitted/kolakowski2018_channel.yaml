# Channel/device configuration for kolakowski2018 fitted at CIR level (uwbml.diagnosis.cir_level).
# Apply with uwbml.diagnosis.cir_level.CirSetup().with_overrides(overrides).
# Held-out sessions: distance 0.628 -> 0.442, per-condition 1.053 -> 0.674, AUC 0.998 -> 0.998
device: dw1000
condition_map:
  los: los
  nlos: drywall
  ndp: ndp
overrides:
  device.link.cir_dynamic_range_db: 45.0
  condition_map.nlos: metal
  material.@nlos.direct_attenuation_db: 23.0
  device.link.noise_figure_db: 4.5
