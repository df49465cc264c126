within InjectionMoulding.Components;
model ReliefValve "Pressure-relief valve of chamber A with a smooth opening characteristic"
  import InjectionMoulding.Units;
  parameter Units.Pressure p_crack "Cracking pressure";
  parameter Units.Conductance G "Conductance of the fully open valve";
  parameter Units.Pressure dp_open "Width of the smooth opening around p_crack";
  input Units.Pressure p "Pressure at the valve inlet (chamber A)";
  Units.VolumeFlowRate Q "Volume flow to tank";
equation
  // Smooth positive part y*(1 + tanh(y/w))/2: exponentially closed below
  // p_crack, G*(p - p_crack) above it, no kink for the integrator.
  Q = G*(p - p_crack)*(1 + tanh((p - p_crack)/dp_open))/2;
end ReliefValve;
