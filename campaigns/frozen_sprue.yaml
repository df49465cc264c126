# Section 6's disturbance, in simulation: in cycle 45 a frozen sprue blocks
# the nozzle and prevents the injection; the ILC must not learn from it.
name: frozen_sprue
description: Section 5 with the nozzle blocked by a frozen sprue in cycle 45
extends: paper.yaml

ilc:
  reject: 10                      # do not learn from a cycle with J > 10 x the recent median

disturbances:
  - {kind: parameters, cycles: [45], parameters: {mould.open: 0}}

# expect: the paper's, inherited; the blocked cycle is not learned from, so J
# still falls at every learned cycle from 15 on (measured: yes; within from 41)
