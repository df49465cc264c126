# The robustness sweep (robustness.yaml) cut to a few minutes on 2 cores:
# the same +-30 % grid in K_melt, three values of Q_ref, two noise levels, one seed.
# Run: ilc sweep campaigns/sweeps/robustness_small.yaml --workers 2
name: robustness_small
description: plant mismatch in K_melt and Q_ref (+-30 %) against the nominal model, two sensor-noise levels, one seed
base: ../machine.yaml
overrides:
  ilc: {cycles: 60}
grid:
  plant.parameters.mould.K_melt: [1.05 GPa, 1.275 GPa, 1.5 GPa, 1.725 GPa, 1.95 GPa]
  plant.parameters.mould.Q_ref: [35 cm^3/s, 50 cm^3/s, 65 cm^3/s]
  noise.p: [0.1 bar, 0.3 bar]
seeds: [1]
store: {trajectories: none, figures: false}
