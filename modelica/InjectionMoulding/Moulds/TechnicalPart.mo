within InjectionMoulding.Moulds;
model TechnicalPart "Injection unit with the mould of the paper's technical part (the defaults of mould)"
  extends InjectionMoulding.InjectionUnit(mould(V_cav = 66e-6, Q_ref = 50e-6, dp_ref = 150e5,
    n_flow = 0.35, dp_reg = 5e5, p_fill = 150e5, K_melt = 1.5e9, dV_full = 0.5e-6, open = 1));
  annotation(experiment(StartTime = 0, StopTime = 4, Interval = 0.001));
end TechnicalPart;
