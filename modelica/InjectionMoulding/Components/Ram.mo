within InjectionMoulding.Components;
model Ram "Injection ram: equation of motion, eq. (18)"
  import InjectionMoulding.Units;
  parameter Units.Mass m "Moving mass at the injection cylinder (Table 1)";
  parameter Units.Area A_B "Piston area in chamber B, rod side (Table 1)";
  parameter Units.Pressure p_B "Pressure in chamber B (rod side connected to tank)";
  parameter Units.Force F_C "Coulomb friction force of the cylinders' seals";
  parameter Units.Velocity v_C "Velocity over which the Coulomb friction is smoothed (tanh)";
  parameter Units.TranslationalDamping d "Viscous friction coefficient (seals and melt in the screw flights)";
  input Units.Force F_A "Hydraulic force on the piston side, p_A*A_A";
  input Units.Force F_L "Load force of the melt in front of the screw";
  Units.Force F_R "Friction force";
  Units.Position x(start = 0, fixed = true) "Ram position, 0 at the start of the stroke";
  Units.Velocity v(start = 0, fixed = true) "Ram velocity";
equation
  F_R = F_C*tanh(v/v_C) + d*v;
  der(x) = v;
  m*der(v) = F_A - p_B*A_B - F_L - F_R;
end Ram;
