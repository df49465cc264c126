# Section 5's settings on a thin-walled part (higher flow resistance).
name: thin_wall
description: Section 5 with the thin-walled mould
extends: paper.yaml

mould: thin_wall                  # campaigns/moulds/thin_wall.yaml

trajectories:
  p:                              # the thin cavity is full at 52.6 mm of stroke, i.e. at 0.98 s
    start: 77 bar
    steps:
      - {t: 0.98 s, value: 96 bar}
      - {t: 2.2 s, value: 80 bar}
      - {t: 3.2 s, value: 64 bar}
    rise: 80 ms

expect:                           # the paper's, with a creep on the floor allowed [measured in brackets]
  monotone_slack: 0.01 %          # [J rises by 0.0025 % at cycle 77]
