"""The links' physics, shared by offline ``simulate`` and the emulator (sim_device).

`physics`: exact ZOH of the link with gravity, friction, current limit and loop;
`disturbance`: the scenario's disturbance schedule per cycle; `links`: the bank of links with
the encoder, stepped in lockstep (measure at t_k, apply over [t_k, t_k+1)). Imports only
`dedc_hil.control` and `dedc_hil.config`: the plant knows no bus and no clock.
"""
