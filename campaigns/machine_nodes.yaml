# The node map of the virtual machine (`ilc machine serve`), in EUROMAP 77/83
# style: the objects and the Act... names follow those companion
# specifications' naming; the feedforward table, the handshake and the
# recording buffer (Ilc..., Recorder...) are what the controller's program
# adds for the ILC: no EUROMAP specification defines them.  A real machine's
# map names its own nodes; `nsu=URI;s=...` finds the namespace by its URI.
# Units are checked against each node's EngineeringUnits where declared.
feedforward:   {node: "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.IlcFeedforward", unit: 1/min}   # N doubles, written
ready:         "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.IlcFeedforwardReady"   # request: the workbench writes value + 1
cycle:         "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.IlcCycle"              # the cycle number j, written
shot_counter:  "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.ActShotCounter"        # + 1 per recorded shot
shot_cycle:    "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.IlcShotCycle"          # the request a shot answered
status:        "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.ActStatus"             # 0 = a good shot
approved:      "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.IlcApproved"           # approve: true, set by an operator
time: {node: "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.Recorder.ActTime", unit: s}                 # N+1
x:    {node: "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.Recorder.ActScrewPosition", unit: mm}       # N+1
p:    {node: "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.Recorder.ActHydraulicPressure", unit: bar}  # N+1
u:    {node: "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.Recorder.ActSpeedCommand", unit: 1/min}     # N, applied
u_r:  {node: "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.Recorder.ActFeedbackCommand", unit: 1/min}  # N, feedback
record:
  n:  {node: "nsu=urn:ilc:virtual-machine;s=InjectionUnit_1.Recorder.ActMotorSpeed", unit: 1/min}       # N+1
