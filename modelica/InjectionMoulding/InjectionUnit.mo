within InjectionMoulding;
model InjectionUnit "Injection unit of a displacement-controlled injection-moulding machine (exported as the FMU)"
  // Inputs and outputs are declared as Real with unit attributes, not with the
  // Units types: pymoca 0.12 drops the input/output prefix of a component
  // whose type is a derived type, and the FMU would lose its causality.
  input Real u(unit = "1/s", displayUnit = "1/min", start = 0) "Speed command to the inverter (the controllers work in 1/min)";
  output Real x(unit = "m", displayUnit = "mm") = ram.x "Ram position, 0 at the start of the stroke";
  output Real p(unit = "Pa", displayUnit = "bar") = chamber.p_A "Hydraulic pressure p_A in chamber A";
  output Real n(unit = "1/s", displayUnit = "1/min") = drive.n "Motor speed";
  output Real p_melt(unit = "Pa", displayUnit = "bar") = screw.p_melt "Melt pressure in front of the screw";
  output Real p_cav(unit = "Pa", displayUnit = "bar") = mould.p_cav "Cavity pressure";
  output Real V_fill(unit = "m3", displayUnit = "cm3") = mould.V_fill "Melt volume that has entered the cavity";
  Components.ServoDrive drive(K_sy = 4.16, V_max = 10, T_0 = 0.02, T_1 = 0.03,
    n_max = 41.6, n_eps = 0.1, n_cmd = u) "Frequency inverter and servo motor";
  Components.Pump pump(V_g = 50.6e-6, G_p = 9.3e-12, n = drive.n, p = chamber.p_A)
    "Constant displacement pump";
  Components.ReliefValve relief(p_crack = 250e5, G = 1e-9, dp_open = 5e5, p = chamber.p_A)
    "Pressure-relief valve of chamber A";
  Components.ChamberA chamber(A_A = 7461.1e-6, K_prime = 6e8, V_dead = 0.5e-3,
    Q = pump.Q, Q_relief = relief.Q, x = ram.x, v = ram.v) "Piston side of the injection cylinders";
  Components.Ram ram(m = 150, A_B = 922.8e-6, p_B = 0, F_C = 500, v_C = 5e-3, d = 2e4,
    F_A = chamber.F_A, F_L = screw.F_L) "Injection ram with screw";
  Components.ScrewChamber screw(A_screw = 962.1e-6, V_s0 = 150e-6, K_melt = mould.K_melt,
    v = ram.v, x = ram.x, Q_nozzle = mould.Q_nozzle) "Melt in front of the screw";
  Components.Mould mould(p_melt = screw.p_melt) "Nozzle, runner and cavity of the technical part";
  annotation(
    experiment(StartTime = 0, StopTime = 4, Interval = 0.001),
    Documentation(info="<html>
<p>Section 4 of the paper, eqs. (15)-(18), with Table 1 in SI:</p>
<table>
<tr><td>A_A</td><td>chamber.A_A</td><td>7461.1 mm2</td></tr>
<tr><td>A_B</td><td>ram.A_B</td><td>922.8 mm2</td></tr>
<tr><td>G_p</td><td>pump.G_p</td><td>9.3e-12 m5/(N s)</td></tr>
<tr><td>K'</td><td>chamber.K_prime</td><td>6e3 bar</td></tr>
<tr><td>K_sy</td><td>drive.K_sy</td><td>4.16 1/(V s)</td></tr>
<tr><td>m</td><td>ram.m</td><td>150 kg</td></tr>
<tr><td>V_g</td><td>pump.V_g</td><td>50.6 cm3 per revolution</td></tr>
</table>
<p>Input <code>u</code> is a speed command in rev/s (the paper's u is the
inverter voltage; here the inverter computes V = u/K_sy and limits it to
+-10 V, i.e. to 2496 1/min).  Outputs x and p are the paper's controlled
variables.  Pressures are gauge pressures; the rod side is at tank
pressure, p_B = 0, so that the state at rest (all states zero, u = 0) is
an equilibrium.  Dimensions not in the paper (dead volume, friction, screw,
relief valve, mould) are chosen for the operating point of section 5; see
modelica/README.md.</p>
</html>"));
end InjectionUnit;
