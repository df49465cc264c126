within InjectionMoulding.Components;
model ScrewChamber "Compressible melt in front of the screw: load force F_L on the ram"
  import InjectionMoulding.Units;
  parameter Units.Area A_screw "Cross-section of the screw";
  parameter Units.Volume V_s0 "Melt volume in front of the screw at x = 0 (dosed shot plus cushion)";
  parameter Units.BulkModulus K_melt "Bulk modulus of the melt";
  input Units.Velocity v "Ram (and screw) velocity";
  input Units.Position x "Ram (and screw) position";
  input Units.VolumeFlowRate Q_nozzle "Melt flow out through the nozzle";
  Units.Volume V_s "Melt volume in front of the screw";
  Units.Pressure p_melt(start = 0, fixed = true) "Melt pressure in front of the screw";
  Units.Force F_L "Load force of the melt on the screw, p_melt*A_screw";
equation
  V_s = V_s0 - A_screw*x;
  der(p_melt) = K_melt/V_s*(A_screw*v - Q_nozzle);
  F_L = p_melt*A_screw;
end ScrewChamber;
