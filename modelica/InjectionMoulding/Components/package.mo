within InjectionMoulding;
package Components "Blocks of the injection unit, one per block of the paper's Figure 4"
  annotation(Documentation(info="<html>
<p>Causal blocks wired by binding their inputs in <code>InjectionUnit</code>:
inverter and servo motor (eq. 15), pump (eq. 16), chamber A (eq. 17), relief
valve, ram (eq. 18), screw chamber and mould (load F_L).</p>
</html>"));
end Components;
