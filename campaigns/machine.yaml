# A "machine" that differs from the learning model: the plant's melt is
# stiffer and its nozzle more restrictive than the technical part's nominal
# values (campaigns/moulds/technical_part.yaml: K_melt 1.5 GPa, Q_ref 50 cm^3/s),
# while the ILC linearises the nominal model; the measurements are noisy.
name: machine
description: Section 5 against a perturbed plant (K_melt +20 %, Q_ref -20 %) with measurement noise
extends: paper.yaml

plant:
  parameters:
    mould.K_melt: 1.8 GPa         # +20 % of 1.5 GPa
    mould.Q_ref: 40 cm^3/s        # -20 % of 50 cm^3/s

model:
  parameters: {}                  # the mould's nominal values

disturbances:
  - {kind: noise, x: 0.02 mm, p: 0.3 bar, seed: 1}   # sensor noise: the floor sits ~2 decades up

expect:                           # the noise floor: later, and no monotone fall [measured in brackets]
  within: {x: 0.1 mm, p: 1 bar, by_cycle: 60}    # [cycle 49]
  final:
    J_ex: {below: 1.5}            # [0.68]
    J_ep: {below: 50}             # [24]
  monotone_from: null             # noise: J wanders on its floor
