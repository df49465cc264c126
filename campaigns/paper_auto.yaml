# Section 5 in a handful of cycles: the step is chosen per cycle by trying
# candidates on the model FMU first (eta: auto, ilc.line_search), along a
# linearisation renewed every cycle, and the pressure may not rise more than
# 3 bar above the packing level (96 bar) while it learns: the update is a
# QP within that ceiling and the inverter's limits (ilc.constraints).
name: paper_auto
description: Section 5 with eta auto and a 99 bar pressure ceiling during learning
extends: paper.yaml

ilc:
  eta: auto
  relinearise: 1                  # the model follows the (fast-changing) learned trajectory
  cycles: 10
  constraints: {p_max: 99 bar, u_limits: true}
