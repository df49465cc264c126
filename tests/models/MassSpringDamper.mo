model MassSpringDamper "m*x'' + d*x' + k*x = F, force input, position output"
  parameter Real m = 2.0 "Mass in kg";
  parameter Real k = 8.0 "Spring stiffness in N/m";
  parameter Real d = 1.6 "Damping in N.s/m";
  input Real F "Force in N";
  output Real x(start = 0.0, fixed = true) "Position in m";
  Real v(start = 0.0, fixed = true) "Velocity in m/s";
equation
  der(x) = v;
  m*der(v) = F - k*x - d*v;
end MassSpringDamper;
