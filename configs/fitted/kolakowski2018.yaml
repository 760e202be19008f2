# Range model of kolakowski2018 fitted by uwbml's closed loop (uwbml.diagnosis.closed_loop).
# predicted distance = true distance + sum of these registered effects' offsets (uwbml.sim.effects).
# Out-of-sample error (session), geometry only: RMSE 0.8643 m, MAE 0.5736 m, P95 1.3342 m
#   + level_bias (level_bias, library): RMSE 0.4759, MAE 0.2620, P95 0.6435 m
#   + constant_offset (constant_offset, library): RMSE 0.4515, MAE 0.2381, P95 0.8895 m
effects:
- name: level_bias
  params:
    covariate: rx_power_dbm
    knots_dbm: [-119.47899627685547, -88.03299713134766, -85.40650177001953, -80.20469665527344, -78.93350219726562,
      -77.76959991455078]
    values_m: [5.437916036213003, 0.6462569144697085, 0.5401827543739921, 0.16261467931912774, 0.24341457725328516,
      0.04319030912108177]
- name: constant_offset
  params:
    offset_m: 0.0004890501320786383
    per_tag_m: {T1: -0.1475930401058333, T2: 0.19465074264481466, T3: 0.06809388681023272, T4: -0.10284674613510783,
      T5: 0.1502174428451655, T6: -0.3269423028109498, T7: 0.011449055866389389, T8: 0.559643756992182, T9: 0.021505131067076095}
