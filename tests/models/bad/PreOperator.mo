model PreOperator
  Real x(start = 1, fixed = true);
  Real y;
equation
  der(x) = -x;
  y = x + pre(x);
end PreOperator;
