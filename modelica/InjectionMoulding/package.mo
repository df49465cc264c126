within ;
package InjectionMoulding "Injection unit of a displacement-controlled injection-moulding machine (plant model for ILC)"
  annotation(Documentation(info="<html>
<p>Plant model of the injection unit described in section 4 of the paper
(frequency inverter and servo motor, constant pump, injection cylinder, ram,
screw chamber) extended by a lumped melt/nozzle/cavity model standing for the
paper's unpublished block &quot;screw chamber&quot;.  The top-level model
<code>InjectionUnit</code> is exported as the FMU; <code>Moulds</code> holds
parameter sets of two moulds, <code>Tests</code> a bench read independently
by rumoca.  All quantities are SI (types in <code>Units</code>), pressures
are gauge pressures (tank = 0).  See modelica/README.md.</p>
</html>"));
end InjectionMoulding;
