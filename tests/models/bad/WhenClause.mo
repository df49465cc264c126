model WhenClause
  Real x(start = 1, fixed = true);
  discrete Real n;
equation
  der(x) = -x;
  when x < 0.5 then
    n = 1;
  end when;
end WhenClause;
