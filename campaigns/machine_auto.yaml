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
