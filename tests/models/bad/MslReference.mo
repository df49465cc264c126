model MslReference "uses a type from the Modelica Standard Library"
  Modelica.Units.SI.Pressure p(start = 1e5, fixed = true);
equation
  der(p) = -p;
end MslReference;
