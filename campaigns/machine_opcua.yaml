# campaigns/machine.yaml learned on a machine over OPC UA instead of in
# simulation: start the virtual machine (or point the endpoint at a real one)
#
#     ilc machine serve campaigns/machine.yaml      # terminal 1: writes pki/ on first start
#     ilc run campaigns/machine_opcua.yaml          # terminal 2
#
# The model (the mould's nominal values, as in machine.yaml) is what learns;
# the machine's noise and mismatch are the machine's own (docs/machine.md).
name: machine_opcua
description: campaigns/machine.yaml on a machine (the virtual one by default) over OPC UA
extends: machine.yaml

plant:
  kind: opcua
  endpoint: opc.tcp://127.0.0.1:4840/ilc
  # The virtual machine's nodes, EUROMAP 77/83-style names: the objects and the
  # Act... names follow those companion specifications' naming; the table, the
  # handshake and the recorder (Ilc..., Recorder...) are what the controller's
  # program adds for the ILC (no EUROMAP specification defines them). A real
  # machine's map names its own nodes, here or in a file (nodes: FILE.yaml).
  nodes:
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
  security:                      # SignAndEncrypt, Basic256Sha256 (the defaults)
    certificate: ../pki/client_cert.der
    private_key: ../pki/client_key.pem
    trust: [../pki/server_cert.der]
  safety: {p_max: 150 bar}       # the model's predicted peak, checked before every write
  timeouts: {connect: 10 s, reconnect: 30 s}

model: {fmu: default, parameters: {}}
