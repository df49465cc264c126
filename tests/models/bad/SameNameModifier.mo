model SameNameModifier "drive(T = T): pymoca 0.12 resolves the right-hand T inside drive"
  model Lag
    parameter Real T = 1;
    Real y(start = 0, fixed = true);
  equation
    der(y) = (1 - y)/T;
  end Lag;
  parameter Real T = 0.2;
  Lag drive(T = T);
end SameNameModifier;
