# Robustness of the paper's learning controller (section 5) to plant mismatch.
# The plant's melt bulk modulus and nozzle flow differ from the learning model's
# by up to +-30 % (the model keeps the technical part's nominal values, 1.5 GPa
# and 50 cm^3/s, as campaigns/machine.yaml does), with sensor noise and three
# noise seeds.  The report answers: over what mismatch does the learning still
# reach 0.1 mm and 1 bar, and by which cycle?
# Run: ilc sweep campaigns/sweeps/robustness.yaml   (150 variants of 60 cycles, ~10 min on 2 cores)
name: robustness
description: plant mismatch in K_melt and Q_ref (+-30 %) against the nominal model, with sensor noise
base: ../machine.yaml              # plant parameters set, model: the mould's nominal values, noise
overrides:
  ilc: {cycles: 60}                # the nominal plant reaches the tolerance by cycle ~41
grid:
  plant.parameters.mould.K_melt: [1.05 GPa, 1.275 GPa, 1.5 GPa, 1.725 GPa, 1.95 GPa]   # -30 % .. +30 %
  plant.parameters.mould.Q_ref: [35 cm^3/s, 42.5 cm^3/s, 50 cm^3/s, 57.5 cm^3/s, 65 cm^3/s]
  noise.p: [0.1 bar, 0.3 bar]      # machine.yaml's 0.3 bar puts the max of |e_p| at ~1 bar by itself
seeds: [1, 2, 3]                   # three draws of the noise (0.02 mm on x)
store: {trajectories: none, figures: false}
