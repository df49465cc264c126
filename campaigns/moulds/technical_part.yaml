name: technical_part
description: technical part of the paper's section 5 (defaults of mould in InjectionMoulding.InjectionUnit)
# Same values as modelica/InjectionMoulding/Moulds/TechnicalPart.mo (tests/test_plant_model.py checks it).
parameters:
  mould.V_cav: 66 cm^3        # fill stroke about 69 mm plus melt compression
  mould.Q_ref: 50 cm^3/s      # nozzle flow at dp_ref
  mould.dp_ref: 150 bar
  mould.n_flow: 0.35          # power-law index, dimensionless
  mould.dp_reg: 5 bar         # linear (Newtonian) below this pressure drop
  mould.p_fill: 150 bar       # cavity pressure at the end of filling
  mould.K_melt: 1.5 GPa       # melt bulk modulus
  mould.dV_full: 0.5 cm^3     # smoothing width of the full-cavity transition
  mould.open: 1               # nozzle open
