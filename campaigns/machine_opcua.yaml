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
  nodes: machine_nodes.yaml
  security:                      # SignAndEncrypt, Basic256Sha256 (the defaults)
    certificate: ../pki/client_cert.der
    private_key: ../pki/client_key.pem
    trust: [../pki/server_cert.der]
  safety: {p_max: 120 bar}       # the model's predicted peak, checked before every write
  timeouts: {connect: 10 s, reconnect: 30 s}

model: {fmu: default, parameters: {}}
