# uwbml channel environments: an 802.15.4a S-V model (configs/channel/ieee802154a.yaml) plus
# the two numbers uwbml adds to place a deterministic direct path in it.
#
# k0_db: Rician K-factor at 1 m (direct-path energy over diffuse energy).  Not a published
#   value: calibrated once (experiments/calibrate_obstacles.py) so that simulated LOS ranging
#   errors match thesis Table 3.3; the diffuse/direct ratio then grows as d^(2-n) with the
#   model's path-loss exponent n (uwbml.channel.pathloss.multipath_to_direct_ratio_db).
# shadowing_db: log-normal shadowing std of the whole link (802.15.4a sigma_S; CM3 uses the
#   report's 1.9 dB that the reference code comments out).
# pdp_reference_distance_m (default 5 m): link distance at which the model's power-delay
#   profile is taken as representative; at other distances every diffuse ray is re-weighted by
#   the extra spreading loss of its excess path (uwbml.channel.link.propagate).  An assumption
#   of uwbml, not a value of the 802.15.4a report (its office campaigns span ~3-28 m).
office_los:      {sv: office_los,      k0_db: 1.36, shadowing_db: 1.9}
office_nlos:     {sv: office_nlos,     k0_db: -6.0, shadowing_db: 3.9}
residential_los: {sv: residential_los, k0_db: 6.0, shadowing_db: 2.22}
residential_nlos: {sv: residential_nlos, k0_db: -6.0, shadowing_db: 3.51}
industrial_los:  {sv: industrial_los,  k0_db: 6.0, shadowing_db: 6.0}
industrial_nlos: {sv: industrial_nlos, k0_db: -6.0, shadowing_db: 6.0}
# ground_roughness_m (default 0, a smooth floor): rms height of the ground's irregularities; the
#   coherent ground reflection keeps exp(-8 (pi h sin psi / lambda)^2) of its amplitude
#   (uwbml.channel.ground.roughness_factor).  outdoor_los: fitted to the Hanyang 2025 LOS ranges at anchor
#   heights 0.5/1.0/1.5/2.0 m (`uwbml run ground_hanyang`; loss flat from 0.15 to 0.3 m, minimum 0.2);
#   at the six held-out heights the share of lost or > 0.5 m-off ranges went 8.4 % -> 0.6 % (measured 0.01 %).
outdoor_los:     {sv: outdoor_los,     k0_db: 6.0, shadowing_db: 0.83, ground_roughness_m: 0.2}
outdoor_nlos:    {sv: outdoor_nlos,    k0_db: -6.0, shadowing_db: 2.0}
