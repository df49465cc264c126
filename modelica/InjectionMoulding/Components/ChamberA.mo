within InjectionMoulding.Components;
model ChamberA "Piston side of the injection cylinders: pressure build-up, eq. (17)"
  import InjectionMoulding.Units;
  parameter Units.Area A_A "Piston area in chamber A (Table 1)";
  parameter Units.BulkModulus K_prime "Effective bulk modulus of the oil (Table 1)";
  parameter Units.Volume V_dead "Oil volume of chamber A and pipe at x = 0";
  input Units.VolumeFlowRate Q "Volume flow from the pump";
  input Units.VolumeFlowRate Q_relief "Volume flow through the relief valve to tank";
  input Units.Position x "Ram position";
  input Units.Velocity v "Ram velocity";
  Units.Volume V_A "Oil volume of chamber A";
  Units.Pressure p_A(start = 0, fixed = true) "Pressure in chamber A";
  Units.Force F_A "Hydraulic force on the piston, p_A*A_A";
equation
  V_A = V_dead + A_A*x;
  der(p_A) = K_prime/V_A*(Q - A_A*v - Q_relief);
  F_A = p_A*A_A;
end ChamberA;
