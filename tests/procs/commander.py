"""A test process that commands both actuators with fixed references, confirmed as the optimiser's and
the controller's are: the far end of a link that a multi-host test cuts."""

from dsim import Process, Var


class Commander(Process):
    rate = 60.0
    commands = ("opt.psi_ref", "control.theta_cmd")
    params = {"psi_ref": 2.0, "theta": 5.0}
    outputs = (Var("opt.psi_ref", unit="deg"), Var("control.theta_cmd", shape=(12,), unit="deg"))

    def setup(self):
        self.bus.write_many({"opt.psi_ref": float(self.p["psi_ref"]),
                             "control.theta_cmd": [float(self.p["theta"])] * 12})


PROCESS = Commander
