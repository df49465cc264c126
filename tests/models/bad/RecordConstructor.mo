model RecordConstructor "record bound by its constructor: pymoca keeps k = 1"
  record Gains
    parameter Real k = 1;
  end Gains;
  parameter Gains P = Gains(k = 3);
  Real x(start = 1, fixed = true);
equation
  der(x) = -P.k*x;
end RecordConstructor;
