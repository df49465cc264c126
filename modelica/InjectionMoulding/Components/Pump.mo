within InjectionMoulding.Components;
model Pump "Constant displacement pump with pressure-dependent leakage, eq. (16)"
  import InjectionMoulding.Units;
  parameter Units.Displacement V_g "Displacement volume per revolution (Table 1)";
  parameter Units.Conductance G_p "Leakage conductance (Table 1)";
  input Units.RotationalSpeed n "Pump shaft speed";
  input Units.Pressure p "Delivery pressure (chamber A)";
  Units.VolumeFlowRate Q "Delivered volume flow";
equation
  Q = V_g*n - G_p*p;
end Pump;
