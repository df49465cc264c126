within InjectionMoulding.Examples;
model FrozenSprue "Frozen sprue (mould.open = 0): the ram compresses the melt and the relief valve limits the pressure"
  import InjectionMoulding.Units;
  parameter Units.RotationalSpeed u_1 = 8 "Speed command (pump leakage alone would balance it at 435 bar)";
  parameter Units.Time t_1 = 0.1 "Rise time of the speed command";
  Units.RotationalSpeed u_cmd "Speed command to the injection unit (not named u: pymoca resolves the modifier unit(u = u) inside unit)";
  InjectionMoulding.InjectionUnit unit(u = u_cmd, mould(open = 0)) "Injection unit with a blocked nozzle";
equation
  u_cmd = u_1*(1 - exp(-(time/t_1)^2));
  annotation(experiment(StartTime = 0, StopTime = 1, Interval = 0.001));
end FrozenSprue;
