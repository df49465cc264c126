within InjectionMoulding.Components;
model ServoDrive "Frequency inverter and servo motor: PT1 with speed-dependent time constant, eq. (15)"
  import InjectionMoulding.Units;
  parameter Units.TransmissionGain K_sy "Transmission gain of the servo motor (Table 1)";
  parameter Units.Voltage V_max "Voltage limit of the inverter's speed input";
  parameter Units.Time T_0 "Motor time constant at standstill";
  parameter Units.Time T_1 "Increase of the motor time constant at full speed";
  parameter Units.RotationalSpeed n_max "Speed at which T(n) = T_0 + T_1 (the speed limit K_sy*V_max)";
  parameter Units.RotationalSpeed n_eps "Regularisation width of |n| in T(n)";
  input Units.RotationalSpeed n_cmd "Speed command";
  Units.Voltage V_cmd "Unlimited inverter voltage, n_cmd/K_sy";
  Units.Voltage V "Inverter voltage, smoothly limited to +-V_max";
  Units.Time T "Speed-dependent motor time constant T(n)";
  Units.RotationalSpeed n(start = 0, fixed = true) "Motor (and pump) speed";
equation
  V_cmd = n_cmd/K_sy;
  // Smooth saturation: identity to within 0.05 % below V_max/2, tends to +-V_max.
  V = V_cmd/(1 + (V_cmd/V_max)^8)^(1/8);
  T = T_0 + T_1*(sqrt(n^2 + n_eps^2) - n_eps)/n_max;
  der(n) = (K_sy*V - n)/T;
  annotation(Documentation(info="<html>
<p>Eq. (15) of the paper, dn/dt = (K_sy*V - n)/T(n).  The paper writes the
inverter input as u in volts (K_sy = 4.16 1/(V s)); the FMU input is a speed
command in SI instead, because the controllers are designed in speed units.
The inverter converts it back, V = n_cmd/K_sy, and limits it smoothly to
+-V_max:</p>
<pre>  V = V_cmd/(1 + (V_cmd/V_max)^8)^(1/8)</pre>
<p>(even power, hence smooth; at V_cmd = V_max/2 it deviates by 0.05 %), so
the speed is limited to K_sy*V_max = 41.6 1/s = 2496 1/min.</p>
<p>T(n) is not given in the paper.  Assumed law: T = T_0 + T_1*|n|/n_max
with |n| regularised as sqrt(n^2 + n_eps^2) - n_eps (zero at rest), i.e. the
motor reacts more slowly at high speed, where the inverter runs into its
current and voltage limits.</p>
</html>"));
end ServoDrive;
