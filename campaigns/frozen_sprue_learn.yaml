# Section 6's disturbance as the paper shows it (Figure 7): in cycle 45 a
# frozen sprue blocks the nozzle and prevents the injection.  Unlike
# frozen_sprue.yaml, which rejects the faulty shot, the ILC here learns from
# the blocked cycle as the paper's did, and recovers cycle by cycle to the
# pre-disturbance level.  The divergence guard survives the shot: it stops
# only when J stays above 10 x the best for 3 learned cycles without falling.
name: frozen_sprue_learn
description: Section 5 with a frozen sprue in cycle 45, learned from and recovered (the paper's Figure 7)
extends: paper.yaml

ilc:
  reject: null                    # learn from every cycle, the blocked one included
  divergence: 10
  divergence_cycles: 3            # one faulty shot is not divergence; J rising over 3 cycles is

disturbances:
  - {kind: parameters, cycles: [45], parameters: {mould.open: 0}}

expect:                           # the paper's, with the blocked shot [measured in brackets]
  # within: paper.yaml's, by cycle 45, before the blockage [cycle 41]
  # final: paper.yaml's: back to the pre-disturbance level by cycle 100 [J_ex 0.093, J_ep 0.30]
  monotone_from: 55               # the blocked shot is a rise and its learning a transient of a few
                                  # cycles; from 10 cycles after it J falls again [every cycle from 48]
