within InjectionMoulding.Tests;
model OpenLoopBench "Injection unit driven by a smooth open-loop speed profile: stroke, fill, pressure build-up"
  import InjectionMoulding.Units;
  parameter Units.RotationalSpeed u_1 = 8 "Injection speed command (about 54 mm/s ram speed)";
  parameter Units.Time t_1 = 0.1 "Rise time of the injection speed command";
  parameter Units.RotationalSpeed u_2 = 2 "Holding speed command (pump leakage at about 109 bar)";
  parameter Units.Time t_2 = 1.7 "Time of the change to the holding speed";
  parameter Units.Time w_2 = 0.05 "Width of the change to the holding speed";
  Units.RotationalSpeed u_cmd "Speed command to the injection unit (not named u: pymoca resolves the modifier unit(u = u) inside unit)";
  InjectionMoulding.InjectionUnit unit(u = u_cmd) "Injection unit with the technical part";
equation
  // Zero with zero slope at t = 0 (exp(-(t/t_1)^2)), so nothing jumps at the start.
  u_cmd = u_1*(1 - exp(-(time/t_1)^2)) - (u_1 - u_2)*(1 + tanh((time - t_2)/w_2))/2;
  annotation(experiment(StartTime = 0, StopTime = 2.5, Interval = 0.001));
end OpenLoopBench;
