within Circuit.Components;
model Resistor "Ideal resistor"
  extends Circuit.Interfaces.OnePort;
  parameter Real R = 1.0 "Resistance in Ohm";
equation
  v = R*i;
end Resistor;
