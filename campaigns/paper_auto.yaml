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

expect:                           # paper.yaml's, for 10 cycles [measured in brackets]
  within: {x: 0.1 mm, p: 1 bar, by_cycle: 10}    # the paper's target, in a tenth of its cycles [cycle 4]
  monotone_from: 2                # a step is taken only if it lowers J: J does not rise once learning
  monotone_slack: 1 %             # has begun [falls to cycle 5, then holds on the floor]
  # final: paper.yaml's (J_ex below 0.2, J_ep below 0.6) [0.075, 0.34]
