within InjectionMoulding;
package Units "SI types of the package (the Modelica Standard Library is not available to the exporter)"
  type Time = Real(final quantity="Time", final unit="s", displayUnit="ms");
  type Voltage = Real(final quantity="Voltage", final unit="V");
  type RotationalSpeed = Real(final quantity="RotationalSpeed", final unit="1/s", displayUnit="1/min")
    "Shaft speed in revolutions per second";
  type TransmissionGain = Real(final quantity="TransmissionGain", final unit="1/(V.s)")
    "Motor speed per inverter voltage";
  type Position = Real(final quantity="Length", final unit="m", displayUnit="mm");
  type Velocity = Real(final quantity="Velocity", final unit="m/s", displayUnit="mm/s");
  type Area = Real(final quantity="Area", final unit="m2", displayUnit="mm2");
  type Volume = Real(final quantity="Volume", final unit="m3", displayUnit="cm3");
  type VolumeFlowRate = Real(final quantity="VolumeFlowRate", final unit="m3/s", displayUnit="cm3/s");
  type Displacement = Real(final quantity="Volume", final unit="m3", displayUnit="cm3")
    "Displaced volume per revolution";
  type Pressure = Real(final quantity="Pressure", final unit="Pa", displayUnit="bar");
  type BulkModulus = Real(final quantity="Pressure", final unit="Pa", displayUnit="bar");
  type Conductance = Real(final quantity="HydraulicConductance", final unit="m5/(N.s)")
    "Volume flow per pressure difference";
  type Mass = Real(final quantity="Mass", final unit="kg");
  type Force = Real(final quantity="Force", final unit="N");
  type TranslationalDamping = Real(final quantity="TranslationalDampingConstant", final unit="N.s/m");
  type Fraction = Real(final quantity="Fraction", final unit="1");
  annotation(Documentation(info="<html>
<p>Typed SI quantities with engineering display units (bar, mm, cm3, 1/min),
declared here because the exporter cannot use the Modelica Standard Library.
Speeds are revolutions per second (unit 1/s); a displacement per revolution is
a volume (m3), so <code>V_g*n</code> is a volume flow.</p>
</html>"));
end Units;
