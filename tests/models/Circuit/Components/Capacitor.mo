within Circuit.Components;
model Capacitor "Ideal capacitor"
  extends Circuit.Interfaces.OnePort(v(start = 0.0, fixed = true));
  parameter Real C = 1.0 "Capacitance in F";
equation
  C*der(v) = i;
end Capacitor;
