within Circuit;
model RCCharge "Constant source charging a capacitor through a resistor"
  parameter Real V0 = 2.0 "Source voltage in V";
  parameter Real R0 = 0.5 "Base resistance in Ohm";
  Components.ConstantVoltage source(V = V0);
  Components.Resistor resistor(R = 2*R0);
  Components.Capacitor capacitor(C = 0.25);
  Components.Ground ground;
  output Real vC "Capacitor voltage in V";
  output Real tau "Time constant from the user function in s";
equation
  connect(source.p, resistor.p);
  connect(resistor.n, capacitor.p);
  connect(capacitor.n, source.n);
  connect(source.n, ground.p);
  vC = capacitor.v;
  tau = timeConstant(resistor.R, capacitor.C);
end RCCharge;
