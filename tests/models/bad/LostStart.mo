model LostStart "fixed start on a variable that depends on two states"
  Real x1;
  Real x2(start = 0, fixed = true);
  Real s(start = 2, fixed = true) "sum of the states";
equation
  s = x1 + x2;
  der(x1) = -x1;
  der(x2) = -x2;
end LostStart;
