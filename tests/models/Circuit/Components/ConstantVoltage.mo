within Circuit.Components;
model ConstantVoltage "Source whose voltage is clipped to be non-negative by an if-expression"
  extends Circuit.Interfaces.OnePort;
  parameter Real V = 1.0 "Nominal voltage in V";
equation
  v = if V > 0 then V else 0;
end ConstantVoltage;
