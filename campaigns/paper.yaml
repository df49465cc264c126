# Section 5 of the paper: the simulation study on the technical part.
# Every quantity carries its unit; the ILC weights are bare numbers in the
# paper's scaling (errors in mm and bar, feedforward in 1/min).
name: paper
description: Section 5 of the paper

plant:
  fmu: default                    # the shipped model InjectionUnit, built when first needed
  roles:
    u: u
    x: x
    p: p
  record: [n, p_melt, p_cav, V_fill]
  parameters: {}
  integrator: {method: rk4, substeps: 4}

mould: technical_part             # campaigns/moulds/technical_part.yaml

trajectories:
  T_a: 1 ms
  duration: 4 s
  x:                              # ram position: a ramp of 55 mm/s (Figure 2)
    start: 0 mm
    segments:
      - {ramp: 55 mm/s, until: 4 s}
    smooth: 50 ms                 # reach 55 mm/s with 1.1 m/s^2, not in zero time
  p:                              # hydraulic pressure: a staircase (Figure 2)
    start: 77 bar                 # = sp: the reference is continuous at the switch
    steps:
      - {t: 1.38 s, value: 96 bar}   # the cavity is full (switch-over position 74.4 mm)
      - {t: 2.4 s, value: 80 bar}
      - {t: 3.2 s, value: 64 bar}
    rise: 80 ms                   # a pressure cannot jump: each step ramps over 80 ms

switch:
  sp: 77 bar                      # 80 % of the pressure level after the switch
  cost: auto

controller:
  K_px: 90 1/min/mm
  K_pp: 10 1/min/bar
  u_min: -2496 1/min
  u_max: 2496 1/min

ilc:
  q_x: 1
  q_p: 0.1
  q_u: 1.0e-6
  eta: 0.15
  transition: 20 ms
  cycles: 100
  relinearise: 5                  # the plant is nonlinear: follow the learned trajectory
  solver: riccati                 # same minimiser as the lifted solution (to 1e-8), O(N)
  linearisation: {method: fast, central: false, rel_step: 1.0e-6}
  reject: null
  divergence: 10

expect:                           # checked by `ilc run` (exit 1, --junit FILE); measured in brackets
  within: {x: 0.1 mm, p: 1 bar, by_cycle: 45}    # section 5: the paper's target by cycle 45 [cycle 41]
  final:                          # cycle 100, about twice what was measured
    J_ex: {below: 0.2}            # [0.087]
    J_ep: {below: 0.6}            # [0.30]
  monotone_from: 15               # J falls at every cycle from 15 on [rises at 13 and 14, after a re-linearisation]
  no_failed_trial: true
