model DerivedCausality "an input declared with a derived type: pymoca 0.12 drops its causality"
  type Speed = Real(unit = "1/s");
  input Speed u;
  Real x(start = 0, fixed = true);
equation
  der(x) = u;
end DerivedCausality;
