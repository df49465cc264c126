# The robustness sweep (robustness.yaml) cut to a few minutes on 2 cores:
# the same +-30 % mismatch grid, one noise seed, 50 cycles.
# Run: ilc sweep campaigns/sweeps/robustness_small.yaml --workers 2
name: robustness_small
description: plant mismatch in K_melt and Q_ref (+-30 %) against the nominal model, sensor noise, one seed
base: ../machine.yaml
overrides:
  ilc: {cycles: 50}
grid:
  plant.parameters.mould.K_melt: [1.05 GPa, 1.275 GPa, 1.5 GPa, 1.725 GPa, 1.95 GPa]
  plant.parameters.mould.Q_ref: [35 cm^3/s, 42.5 cm^3/s, 50 cm^3/s, 57.5 cm^3/s, 65 cm^3/s]
seeds: [1]
store: {trajectories: none, figures: false}
