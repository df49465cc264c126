# Section 5's settings on a thin-walled part (higher flow resistance).
name: thin_wall
description: Section 5 with the thin-walled mould
extends: paper.yaml

mould: thin_wall                  # campaigns/moulds/thin_wall.yaml
