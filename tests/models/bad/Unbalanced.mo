model Unbalanced "z has no equation"
  Real x(start = 1, fixed = true);
  Real zFree;
equation
  der(x) = -x;
end Unbalanced;
