within InjectionMoulding.Components;
model Mould "Nozzle, runner and cavity: power-law melt flow, filling resistance, melt compression"
  import InjectionMoulding.Units;
  parameter Units.Volume V_cav = 66e-6 "Cavity volume (part and runner)";
  parameter Units.VolumeFlowRate Q_ref = 50e-6 "Nozzle flow at the reference pressure drop dp_ref";
  parameter Units.Pressure dp_ref = 150e5 "Reference pressure drop over nozzle, runner and gate";
  parameter Units.Fraction n_flow = 0.35 "Power-law (flow behaviour) index of the melt";
  parameter Units.Pressure dp_reg = 5e5 "Pressure drop below which the flow law turns linear (Newtonian plateau)";
  parameter Units.Pressure p_fill = 150e5 "Cavity pressure at the end of filling (flow-length resistance at the design rate)";
  parameter Units.BulkModulus K_melt = 1.5e9 "Bulk modulus of the melt (in the cavity and in front of the screw)";
  parameter Units.Volume dV_full = 0.5e-6 "Volume over which the transition to a full cavity is smoothed";
  parameter Units.Fraction open = 1 "Nozzle blockage factor: 1 open, 0 frozen sprue";
  input Units.Pressure p_melt "Melt pressure in front of the screw";
  Units.Pressure dp "Pressure drop from the screw chamber to the cavity";
  Units.VolumeFlowRate Q_nozzle "Melt flow through the nozzle into the cavity";
  Units.Fraction phi(start = 0, fixed = true) "Melt volume that has entered the cavity relative to V_cav (above 1 when over-packed)";
  Units.Volume V_fill "Melt volume that has entered the cavity (at zero pressure)";
  Units.Volume V_over "Melt volume beyond the cavity volume, compressed in the full cavity";
  Units.Volume V_front "Cavity volume behind the flow front, min(V_fill, V_cav)";
  Units.Pressure p_cav "Cavity pressure (at the gate)";
equation
  dp = p_melt - p_cav;
  // Power law Q ~ dp^(1/n) through a reference point, regularised to a linear
  // law for |dp| << dp_reg (finite zero-shear viscosity).
  Q_nozzle = open*Q_ref*(dp/dp_ref)*((dp^2 + dp_reg^2)/dp_ref^2)^((1/n_flow - 1)/2);
  // The state is the relative fill phi, of order 1, rather than V_fill (order
  // 1e-5 m3): integrators scale absolute tolerances with the nominal value,
  // which the FMU reports as 1, so V_fill as a state would be integrated to
  // a tolerance of the order of the smoothing width dV_full.
  der(phi) = Q_nozzle/V_cav;
  V_fill = phi*V_cav;
  // Smooth positive part of V_fill - V_cav (exponentially zero while filling).
  V_over = (V_fill - V_cav)*(1 + tanh((V_fill - V_cav)/dV_full))/2;
  V_front = V_fill - V_over;
  p_cav = p_fill*V_front/V_cav + K_melt/V_cav*V_over;
  annotation(Documentation(info="<html>
<p>All properties of mould and material in one component (<code>mould.*</code> in
the FMU); the defaults are the technical part of the paper's section 5.</p>
<ul>
<li><b>Nozzle, runner and gate</b>: power-law (Ostwald-de Waele) melt, for
which the flow through a fixed channel is Q ~ dp^(1/n) (Bird, Armstrong,
Hassager, <i>Dynamics of Polymeric Liquids</i>, vol. 1, 1987; Tadmor, Gogos,
<i>Principles of Polymer Processing</i>, 2006).  Written through a reference
point (Q_ref at dp_ref) so that all parameters have plain units:
<pre>  Q = open*Q_ref*(dp/dp_ref)*((dp^2 + dp_reg^2)/dp_ref^2)^((1/n - 1)/2)</pre>
which is Q_ref*sign(dp)*(|dp|/dp_ref)^(1/n) for |dp| &gt;&gt; dp_reg and linear
below (a Newtonian plateau as in the Carreau law), hence smooth at dp = 0.</li>
<li><b>Filling</b>: in the Hele-Shaw approximation of cavity filling
(Hieber, Shen, J. Non-Newtonian Fluid Mech. 7 (1980) 1-32) the gate pressure
needed to drive the flow front grows with the flow length, i.e. with the
filled fraction.  Lumped: p_cav = p_fill*V_front/V_cav while filling, with
p_fill the gate pressure at the end of filling at the design injection rate.</li>
<li><b>Full cavity</b>: the melt pushed in beyond V_cav is compressed,
p_cav += K_melt/V_cav*V_over, with a linearised Tait equation (constant bulk
modulus K_melt, about 1.5 GPa for thermoplastic melts at moderate pressure).
The transition is smoothed over dV_full (tanh positive part).</li>
<li><b>Frozen sprue</b>: <code>open</code> scales the nozzle flow; 0 blocks it.</li>
</ul>
<p>Not modelled: cooling, shrinkage, freezing of the gate during packing,
temperature dependence of the viscosity; melt may flow back at falling
pressure.</p>
</html>"));
end Mould;
