model Nonlinear "Smooth nonlinear test model for directional derivatives and the built-in shims"
  parameter Real a = 1.5;
  parameter Real b = 0.7;
  input Real u;
  output Real y;
  Real x1(start = 0.3, fixed = true);
  Real x2(start = -0.2, fixed = true);
  Real w "Algebraic, solved from an affine block";
equation
  der(x1) = -a*sin(x1) + x2*u + w;
  der(x2) = -x2^3 + exp(-b*x1) - tanh(u);
  2*w + b*x1 = noEvent(atan2(x2, 1.0));
  y = x1*x2 + smooth(1, semiLinear(x2, 2.0, 0.5)) + homotopy(cos(x1), 1.0);
end Nonlinear;
