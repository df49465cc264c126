# machine.yaml (model mismatch and sensor noise) with eta auto and the 99 bar
# ceiling: candidates are judged by the measured error plus the model's
# predicted change (scaled by the gain the last step showed), not by the
# model's own output, and corrected for the noise a step would learn.
name: machine_auto
description: machine.yaml with eta auto and a 99 bar pressure ceiling during learning
extends: machine.yaml

ilc:
  eta: auto
  relinearise: 1
  cycles: 25
  constraints: {p_max: 99 bar, u_limits: true}

expect:                           # machine.yaml's, for 25 cycles [measured in brackets]
  # sensor noise of 0.3 bar puts the largest pressure error near 3.5 sigma ~ 1 bar at best, so the
  # paper's 1 bar cannot be a pass criterion here; twice the paper's tolerances, by cycle 15
  within: {x: 0.2 mm, p: 2 bar, by_cycle: 15}    # [cycle 6]
  # final: machine.yaml's (J_ex below 1.5, J_ep below 50) [0.67, 25]
