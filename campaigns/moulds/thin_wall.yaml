name: thin_wall
description: thin-walled part, higher flow resistance (smaller cavity, lower Q_ref at the same dp_ref, higher filling pressure)
# Same values as modelica/InjectionMoulding/Moulds/ThinWall.mo (tests/test_plant_model.py checks it).
parameters:
  mould.V_cav: 45 cm^3
  mould.Q_ref: 30 cm^3/s
  mould.dp_ref: 150 bar
  mould.n_flow: 0.35
  mould.dp_reg: 5 bar
  mould.p_fill: 250 bar
  mould.K_melt: 1.5 GPa
  mould.dV_full: 0.5 cm^3
  mould.open: 1
