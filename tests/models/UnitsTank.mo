model UnitsTank "A compressible volume filled through a conductance: units on every variable"
  type Pressure = Real(final quantity="Pressure", final unit="Pa", displayUnit="bar");
  type Conductance = Real(final quantity="HydraulicConductance", final unit="m5/(N.s)");
  type Displacement = Real(final quantity="Volume", final unit="m3", displayUnit="cm3");
  parameter Pressure K = 1.5e9 "Bulk modulus";
  parameter Conductance G = 1e-11 "Leakage conductance";
  parameter Displacement V_g = 5e-5 "Pump displacement per revolution";
  parameter Real V(unit="m3") = 1e-3 "Volume";
  parameter Real open(unit="1") = 1 "Valve opening";
  parameter Real plain = 2 "No unit";
  input Real n(unit="1/s", displayUnit="1/min") "Pump speed";
  output Real p(unit="Pa", displayUnit="bar", start = 0.0, fixed = true) "Pressure";
equation
  der(p) = K/V*(open*V_g*n - plain*G*p);
end UnitsTank;
