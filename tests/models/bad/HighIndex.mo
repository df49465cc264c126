model HighIndex "Two states tied by an algebraic constraint: index 2"
  Real x1(start = 1, fixed = true);
  Real x2(start = 1, fixed = true);
  Real f;
equation
  der(x1) = -x1 + f;
  der(x2) = -2*x2 - f;
  x1 = x2;
end HighIndex;
