"""A small raceway plant behind an OPC UA server of another stack (Python asyncua), laid out as
a PLC vendor would: its own namespace URI (not at index 2), its own node names, PLC types
(REAL = Float, INT = Int16), a CO2 flow in m3/h and a setpoint in % of a 10 L/min mass-flow
controller, no plant-clock tag and no controller-status tags. Run by foreign_plant.rs.

The plant: first order plus dead time from the CO2 flow to the pH (the UAL benchmark's pH
model's shape: tau 1051 s, dead time 400 s), pushed up by photosynthesis under a clear-sky
day's irradiance, measured with noise and a 0.01 quantisation. Its PLC runs a local PI on the
CO2 valve whenever the heartbeat register has not changed for 3 scans (30 s), and flags it.

Usage:
  foreign_plant.py serve PORT TICKS SUMMARY   lockstep: one 10 s plant tick per heartbeat change,
                                              from 06:00; after TICKS ticks (or SIGTERM) it
                                              writes SUMMARY (JSON) and exits
  foreign_plant.py alone TICKS                the PLC's local PI alone for TICKS ticks from 06:00;
                                              prints the same summary
Summary: ticks, local_ticks (the PLC had the valve), iae (|pH - 8| * 10 s over the ticks with
irradiance above 100 W/m2), active_ticks, co2_l (litres injected).
"""

import asyncio
import collections
import datetime
import json
import math
import random
import signal
import sys

NAMESPACE = "urn:example:raceway-plc"
TICK_S = 10.0
SETPOINT_PH = 8.0
TAU_S = 1051.0
DEAD_S = 400.0
GAIN_PH_PER_L_MIN = -0.12
LIGHT_PH_PER_W_M2 = 0.0006
DARK_PH = 8.2
LOCAL_KP = -20.0
LOCAL_TI_S = 1200.0
WATCHDOG_TICKS = 3


class Plant:
    """The raceway and its PLC, one 10 s scan at a time."""

    def __init__(self, seed=7):
        self.rng = random.Random(seed)
        self.t_s = 6 * 3600.0
        self.ph = DARK_PH
        self.line = collections.deque([0.0] * int(DEAD_S / TICK_S))
        self.integral = 0.0
        self.local = True
        self.silent = WATCHDOG_TICKS
        self.flow_l_min = 0.0
        self.cloud = 1.0
        self.ph_measured = round(DARK_PH, 2)
        self.summary = {"ticks": 0, "local_ticks": 0, "iae": 0.0, "active_ticks": 0, "co2_l": 0.0}

    def irradiance(self):
        hour = self.t_s / 3600.0
        clear = max(0.0, 1000.0 * math.sin(math.pi * (hour - 6.5) / 12.0))
        return clear * self.cloud

    def measured_ph(self):
        return round(self.ph + self.rng.gauss(0.0, 0.004), 2)

    def local_pi(self, ph):
        """The PLC's PI, e = setpoint - pH (a negative gain: pH above the setpoint opens the
        valve), with conditional integration; off in the dark."""
        if self.irradiance() < 100.0:
            self.integral = 0.0
            return 0.0
        error = SETPOINT_PH - ph
        raw = LOCAL_KP * (error + self.integral / LOCAL_TI_S)
        # Integrate unless saturated and the error drives further into it (gain < 0).
        if 0.0 < raw < 10.0 or (raw <= 0.0 and error < 0.0) or (raw >= 10.0 and error > 0.0):
            self.integral += error * TICK_S
        return min(10.0, max(0.0, raw))

    def scan(self, heartbeat_moved, remote_l_min):
        """One scan: the watchdog, the valve, the plant."""
        self.silent = 0 if heartbeat_moved else self.silent + 1
        self.local = self.silent >= WATCHDOG_TICKS
        ph_meas = self.measured_ph()
        self.ph_measured = ph_meas
        if self.local:
            command = self.local_pi(ph_meas)
        else:
            command = min(10.0, max(0.0, remote_l_min))
            # Bumpless: the local PI starts from what the remote setpoint applied.
            self.integral = 0.0
        self.flow_l_min = 0.0 if command < 0.5 else round(command, 1)
        self.line.append(self.flow_l_min)
        delivered = self.line.popleft()
        if self.rng.random() < 0.01:
            self.cloud = self.rng.uniform(0.5, 1.0)
        target = DARK_PH + LIGHT_PH_PER_W_M2 * self.irradiance() + GAIN_PH_PER_L_MIN * delivered
        self.ph += (target - self.ph) * (1.0 - math.exp(-TICK_S / TAU_S))
        self.t_s += TICK_S
        s = self.summary
        s["ticks"] += 1
        s["local_ticks"] += int(self.local)
        s["co2_l"] += self.flow_l_min * TICK_S / 60.0
        if self.irradiance() > 100.0:
            s["active_ticks"] += 1
            s["iae"] += abs(ph_meas - SETPOINT_PH) * TICK_S


async def serve(port, ticks, summary_path):
    from asyncua import Server, ua

    plant = Plant()
    server = Server()
    await server.init()
    server.set_endpoint(f"opc.tcp://127.0.0.1:{port}/plc/")
    server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
    await server.register_namespace("urn:example:vendor-diagnostics")
    ns = await server.register_namespace(NAMESPACE)
    plc = await server.nodes.objects.add_object(ns, "PLC1")

    async def variable(name, value, variant, writable=False):
        node = await plc.add_variable(ua.NodeId(name, ns), name, ua.Variant(value, variant))
        if writable:
            await node.set_writable()
        return node

    nodes = {
        "ph": await variable("AI_pH", 0.0, ua.VariantType.Float),
        "irr": await variable("AI_Irradiance", 0.0, ua.VariantType.Float),
        "temp": await variable("AI_CultureTemp", 0.0, ua.VariantType.Float),
        "do": await variable("AI_DO", 0.0, ua.VariantType.Float),
        "air": await variable("AI_AirFlow", 0.0, ua.VariantType.Float),
        "dil": await variable("AI_Dilution", 0.0, ua.VariantType.Float),
        "co2": await variable("AI_CO2Flow_m3h", 0.0, ua.VariantType.Float),
        "sp": await variable("AO_CO2_SP_pct", 0.0, ua.VariantType.Float, writable=True),
        "hb": await variable("HB_Counter", 0, ua.VariantType.Int16, writable=True),
        "local": await variable("LocalControl", True, ua.VariantType.Boolean),
    }

    async def publish():
        now = datetime.datetime.now(datetime.timezone.utc)

        async def put(node, value, variant):
            dv = ua.DataValue(ua.Variant(value, variant), SourceTimestamp=now, ServerTimestamp=now)
            await server.write_attribute_value(node.nodeid, dv)

        await put(nodes["ph"], plant.ph_measured, ua.VariantType.Float)
        await put(nodes["irr"], plant.irradiance(), ua.VariantType.Float)
        await put(nodes["temp"], 24.0, ua.VariantType.Float)
        await put(nodes["do"], 150.0, ua.VariantType.Float)
        await put(nodes["air"], 0.0, ua.VariantType.Float)
        await put(nodes["dil"], 0.0, ua.VariantType.Float)
        await put(nodes["co2"], plant.flow_l_min * 60.0 / 1000.0, ua.VariantType.Float)
        await put(nodes["local"], plant.local, ua.VariantType.Boolean)

    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    state = {"hb": 0}

    async def after_write(event, _dispatcher):
        """Lockstep: a heartbeat that changed is one plant scan, done before the Write's
        response goes back (the setpoint comes first in the same request)."""
        for item, status in zip(event.request_params.NodesToWrite, event.response_params):
            if item.NodeId == nodes["hb"].nodeid and status.is_good():
                hb = item.Value.Value.Value
                if hb != state["hb"]:
                    state["hb"] = hb
                    percent = await nodes["sp"].read_value()
                    plant.scan(True, percent * 0.1)
                    await publish()
                    if plant.summary["ticks"] >= ticks:
                        stop.set()

    from asyncua.common.callback import CallbackType

    server.subscribe_server_callback(CallbackType.PostWrite, after_write)
    async with server:
        await publish()
        print("ready", flush=True)
        await stop.wait()
    with open(summary_path, "w") as f:
        json.dump(plant.summary, f)


def alone(ticks):
    plant = Plant()
    for _ in range(ticks):
        plant.scan(False, 0.0)
    print(json.dumps(plant.summary))


if __name__ == "__main__":
    if sys.argv[1] == "serve":
        asyncio.run(serve(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]))
    else:
        alone(int(sys.argv[2]))
