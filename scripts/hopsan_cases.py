"""Make the HopsanCLI reference traces of tests/data/ (tests/test_hopsan.py).

    python scripts/hopsan_cases.py "PATH/TO/Models/Example Models/Position Servo.hmf" \
        PATH/TO/hopsancli PATH/TO/libdefaultcomponentlibrary.so [--case NAME ...]

HopsanCLI is built without Qt by the script that ../shared/hopsan/scripts/build_hopsancli.sh
names (Hopsan/hopsan at 0c3995ee4eaae95adae1e76642bcedc87c886322). Each case is Hopsan's
"Position Servo" example cut down so that every element has a tunebench counterpart: the pump,
relief valve and supply volume become a pressure source at p_s, the PI controller a sine on the
spool demand (tunebench's "openloop" controller, u = 1 V sin(2 pi t), times K_i), the load
spring is removed, the valve is zero-lapped with an inactive spool limit, and the parameters
are tunebench's defaults (PlantParams) without Coulomb friction (Hopsan's mass has none) and a
100 Hz / 0.7 spool. Hopsan's stroke runs 0..s_l with the piston at x0 = s_l / 2 at t = 0
(tunebench's x_p = 0), so Hopsan's dead volumes are V_1 = V01 - A1 x0, V_2 = V02 - A2 (s_l - x0).

Cases ``position-servo-dt1e-4`` and ``-dt1e-5``: the Position Servo itself at two time steps.
Cases: ``openloop`` (the symmetrical cylinder; its file predates this script, which makes it again
with every number equal, only printed in another format) and ``singlerod-openloop`` (A2 = A1 / 2,
the pressures at rest A1 p1 = A2 p2, p1 + p2 = p_s, tunebench's default for that cylinder). Hopsan
runs at 10 us and logs every 1 ms (node values: no sensor lag but in x_sensor_m, v_sensor_ms).

Case ``openloop-multisine``: the symmetrical open loop driven by tunebench's identification
multisine (12 Hopsan sine sources summed), written every 0.2 ms as a record for ``tunebench
identify`` (time [s], u [V], x [m], p1 [Pa], p2 [Pa]; tests/test_identify_hopsan.py).
Case ``singlerod-openloop-multisine``: the same with A2 = A1 / 2.
"""

from __future__ import annotations

import argparse
import csv
import math
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"
COMMIT = "0c3995ee4eaae95adae1e76642bcedc87c886322"

# tunebench's PlantParams defaults (tunebench/model/plant.py)
P_S, P_R = 6.0e6, 0.0
BETA, MASS, DAMPING = 1.5e8, 80.0, 80.0
K_I, V01, V02, C_T = 4.0e-5, 2.0e-3, 2.0e-3, 9.0e-12
C_D, A1, GRADIENT, RHO = 0.6, 2.0e-4, 0.025, 850.0
SPOOL_HZ, SPOOL_ZETA = 100.0, 0.7
STROKE, X0 = 2.0, 1.0

CASES = {"openloop": 1.0, "singlerod-openloop": 0.5}  # name -> area ratio A2 / A1
# Case ``openloop-multisine``: the symmetrical open loop driven by tunebench's identification
# multisine (tunebench/identification/experiment.py: 2 s, harmonics of 0.5 Hz from 0.5 to
# 20 Hz, Schroeder phases, max |u| = 1 V), a sum of Hopsan sine sources, written as a record
# that ``tunebench identify`` reads (tests/test_identify_hopsan.py), logged every 0.2 ms
RECORD_CASE, RECORD_FILE = "openloop-multisine", "hopsan_cli_openloop_multisine_record.csv"
RECORDS = {  # record case -> (area ratio A2 / A1, file)
    RECORD_CASE: (1.0, RECORD_FILE),
    "singlerod-openloop-multisine": (0.5, "hopsan_cli_singlerod_openloop_multisine_record.csv"),
}
MS_DURATION, MS_AMPLITUDE, MS_LOW, MS_HIGH, MS_LINES = 2.0, 1.0, 0.5, 20.0, 12
FILES = {
    "openloop": "hopsan_cli_openloop_1V_1Hz.csv",
    "singlerod-openloop": "hopsan_cli_singlerod_openloop_1V_1Hz.csv",
}
COLUMNS = {  # ours -> HopsanCLI's full-CSV column
    "time_s": "Time",
    "x_load_m": "Mass#P2#Position",
    "v_load_ms": "Mass#P2#Velocity",
    "xv_cmd_m": "4_3_Servo_Valve#in#Value",
    "xv_m": "4_3_Servo_Valve#xv#Value",
    "p_A_Pa": "4_3_Servo_Valve#PA#Pressure",
    "p_B_Pa": "4_3_Servo_Valve#PB#Pressure",
    "p_P_Pa": "4_3_Servo_Valve#PP#Pressure",
    "p_T_Pa": "4_3_Servo_Valve#PT#Pressure",
    "q_A_m3s": "4_3_Servo_Valve#PA#Flow",
    "q_B_m3s": "4_3_Servo_Valve#PB#Flow",
    "q_leak_m3s": "Cylinder_C#q_leak#Value",
    "f_cyl_N": "Cylinder_C#P3#Force",
    "x_sensor_m": "Position_Sensor#out#Value",
    "v_sensor_ms": "Velocity_Sensor#out#Value",
}
DROP = {
    "Q_type_Fixed_Displacement_Pump_1", "Tank_C_2", "Pressure_Relief_Valve", "Tank_C_1",
    "Hydraulic_Volume_Multi_Port", "Step", "Subtract", "GainP", "GainI", "Integrator", "Add",
    "Translational_Spring", "Fixed_Position_Attachment", "Sink", "Scope",
}  # fmt: skip


def multisine_lines() -> list[tuple[float, float, float]]:
    """(f Hz, amplitude V, phase rad) of each line of experiment.multisine's signal, scaled so
    that max |u| = MS_AMPLITUDE on a 1 us grid (its own grid's maximum differs by < 1e-6)."""
    import numpy as np

    f0 = 1.0 / MS_DURATION
    harmonics = np.unique(np.round(np.geomspace(max(1.0, MS_LOW / f0), MS_HIGH / f0, MS_LINES)))
    k = np.arange(1, harmonics.size + 1)
    phases = -math.pi * k * (k - 1) / harmonics.size
    t = np.arange(0.0, MS_DURATION, 1e-6)
    peak = max(
        float(np.abs(sum(np.sin(2 * math.pi * f0 * h * chunk + ph)
                         for h, ph in zip(harmonics, phases, strict=True))).max())
        for chunk in np.array_split(t, 20)
    )  # fmt: skip
    return [(f0 * h, MS_AMPLITUDE / peak, ph) for h, ph in zip(harmonics, phases, strict=True)]


def model(source: Path, ratio: float, lines: list | None = None) -> ET.ElementTree:
    """Position Servo cut down to the open loop, with A2 = ratio A1; ``lines``: (f, a, phi)
    of sines summed as the spool demand (times K_i) instead of the 1 V 1 Hz sine."""
    a2 = ratio * A1
    p1, p2 = P_S * (ratio / (1.0 + ratio)), P_S * (1.0 / (1.0 + ratio))
    tree = ET.parse(source)
    system = tree.getroot().find("system")
    objects, conns = system.find("objects"), system.find("connections")
    system.set("name", "TunebenchOpenLoop")
    for comp in list(objects):
        if comp.get("name") in DROP:
            objects.remove(comp)
    for c in list(conns):
        if c.get("startcomponent") in DROP or c.get("endcomponent") in DROP:
            conns.remove(c)

    def setp(name: str, **values: float) -> None:
        params = next(c for c in objects if c.get("name") == name).find("parameters")
        for key, value in values.items():
            key = key.replace("__", "#")
            hit = [p for p in params if p.get("name") == key]
            if hit:
                hit[0].set("value", repr(float(value)))
            else:
                ET.SubElement(
                    params, "parameter", name=key, value=repr(float(value)), type="double", unit=""
                )

    def add(typename: str, name: str, **values: float) -> None:
        comp = ET.SubElement(objects, "component", typename=typename, name=name)
        ET.SubElement(comp, "parameters")
        setp(name, **values)

    def connect(c1: str, port1: str, c2: str, port2: str) -> None:
        ET.SubElement(
            conns, "connect", startcomponent=c1, startport=port1, endcomponent=c2, endport=port2
        )

    setp(
        "4_3_Servo_Valve", C_q__Value=C_D, rho__Value=RHO, d__Value=GRADIENT / math.pi,
        x_pa__Value=0.0, x_pb__Value=0.0, x_at__Value=0.0, x_bt__Value=0.0, x_vmax__Value=1.0,
        omega_h=2 * math.pi * SPOOL_HZ, delta_h=SPOOL_ZETA,
    )  # fmt: skip
    setp(
        "Cylinder_C", A_1__Value=A1, A_2__Value=a2, s_l__Value=STROKE, V_1__Value=V01 - A1 * X0,
        V_2__Value=V02 - a2 * (STROKE - X0), B_p__Value=0.0, Beta_e__Value=BETA,
        c_leak__Value=C_T, P1__Pressure=p1, P1__WaveVariable=p1, P2__Pressure=p2,
        P2__WaveVariable=p2, P3__Position=-X0, P3__Velocity=0.0,
    )  # fmt: skip
    setp("Mass", m=MASS, B__Value=DAMPING, k__Value=0.0, x_min__Value=-10.0, x_max__Value=10.0)
    setp("Tank_C", p=P_R)
    add("HydraulicPressureSourceC", "Supply", p__Value=P_S, P1__WaveVariable=P_S)
    if lines is None:
        add(
            "SignalSineWave", "Spool_Demand", f__Value=1.0, y_A__Value=K_I * 1.0,
            y_offset__Value=0.0, t_start__Value=0.0,
        )  # fmt: skip
    else:  # Hopsan's sine is y_A sin(2 pi f (t - t_start - y_offset)): y_offset = -phi/(2 pi f)
        for i, (f, a, phi) in enumerate(lines):
            add(
                "SignalSineWave", f"Line_{i}", f__Value=f, y_A__Value=K_I * a,
                y_offset__Value=-phi / (2 * math.pi * f), t_start__Value=0.0,
            )  # fmt: skip
        last = "Line_0"
        for i in range(1, len(lines)):
            name = "Spool_Demand" if i == len(lines) - 1 else f"Sum_{i}"
            add("SignalAdd", name)
            connect(last, "out", name, "in1")
            connect(f"Line_{i}", "out", name, "in2")
            last = name
    add("MechanicForceTransformer", "Zero_Force", F__Value=0.0, P1__Position=X0, P1__Velocity=0.0)
    add("MechanicSpeedSensor", "Velocity_Sensor")
    connect("Supply", "P1", "4_3_Servo_Valve", "PP")
    connect("Spool_Demand", "out", "4_3_Servo_Valve", "in")
    connect("Zero_Force", "P1", "Mass", "P2")
    connect("Velocity_Sensor", "P1", "Mass", "P2")
    times = system.find("simulationtime")
    times.set("start", "0")
    times.set("stop", "2")
    times.set("timestep", "1e-5")
    return tree


def simulate(tree: ET.ElementTree, cli: Path, library: Path, samples: int) -> tuple[list, list]:
    """HopsanCLI on the model ``tree``, ``samples`` logged rows: (header, rows) of its full CSV."""
    with tempfile.TemporaryDirectory() as tmp:
        hmf, full = Path(tmp) / "case.hmf", Path(tmp) / "full.csv"
        tree.write(hmf, encoding="UTF-8", xml_declaration=True)
        subprocess.run(
            [str(cli), "-e", str(library), "-m", str(hmf), "-s", "hmf", "-l", str(samples),
             "--resultsFullCSV", str(full), "--resultsCSVSort", "cols"],
            check=True, capture_output=True,
        )  # fmt: skip
        with full.open() as f:
            rows = list(csv.reader(f))
    return rows[0], [r for r in rows[3:] if r]  # rows 1, 2: aliases and units


def run(case: str, source: Path, cli: Path, library: Path) -> Path:
    header, data = simulate(model(source, CASES[case]), cli, library, 2001)
    index = [header.index(COLUMNS[k]) for k in COLUMNS]
    ratio = CASES[case]
    what = (
        "tunebench's default plant" if ratio == 1.0 else f"tunebench's plant with A2 = {ratio:g} A1"
    )
    out = DATA / FILES[case]
    with out.open("w", newline="") as f:
        f.write(
            f"# source: HopsanCLI (built from Hopsan/hopsan at {COMMIT} without Qt) running"
            f" scripts/hopsan_cases.py's {case!r} (derived from 'Models/Example Models/Position"
            f" Servo.hmf'): {what}, open loop, 1 V 1 Hz; node values every 1 ms\n"
        )
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(COLUMNS)
        for row in data:
            writer.writerow([repr(float(row[i])) for i in index])
    return out


def run_record(case: str, source: Path, cli: Path, library: Path) -> Path:
    """A :data:`RECORDS` case as a record (time, u, x, p1, p2 with units): u the spool demand
    Hopsan's valve got over K_i, x the piston from mid-stroke (tunebench's x_p)."""
    ratio, name = RECORDS[case]
    header, data = simulate(model(source, ratio, multisine_lines()), cli, library, 10001)
    cols = [header.index(COLUMNS[k]) for k in ("time_s", "xv_cmd_m", "x_load_m", "p_A_Pa",
                                                 "p_B_Pa")]  # fmt: skip
    out = DATA / name
    what = (
        "tunebench's default plant" if ratio == 1.0 else f"tunebench's plant with A2 = {ratio:g} A1"
    )
    with out.open("w", newline="") as f:
        f.write(
            f"# source: HopsanCLI (built from Hopsan/hopsan at {COMMIT} without Qt) running"
            f" scripts/hopsan_cases.py's {case!r}: {what} without"
            " Coulomb friction, 100 Hz / 0.7 spool, open loop, a 2 s 0.5..20 Hz multisine of"
            " 1 V; node values every 0.2 ms at a 10 us step\n"
        )
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["time [s]", "u [V]", "x [m]", "p1 [Pa]", "p2 [Pa]"])
        for row in data:
            t, xv, x, p1, p2 = (float(row[i]) for i in cols)
            writer.writerow([f"{t:.6g}", f"{xv / K_I:.10g}", f"{x - X0:.10g}", f"{p1:.10g}",
                             f"{p2:.10g}"])  # fmt: skip
    return out


# Hopsan's Position Servo itself, unchanged but for its time step: tests/test_hopsan.py compares
# tunebench's hopsan-position-servo scenario with it, and estimates Hopsan's own numerical error
# from the two steps (its solver is first order in dt)
SERVO_CASES = {"position-servo-dt1e-4": 1e-4, "position-servo-dt1e-5": 1e-5}
SERVO_COLUMNS = ("time_s", "x_load_m", "xv_m", "p_A_Pa", "p_B_Pa", "p_P_Pa")


def run_servo(case: str, source: Path, cli: Path, library: Path) -> Path:
    """The unchanged Position Servo at the case's time step, logged every 1 ms for 3 s."""
    tree = ET.parse(source)
    tree.getroot().find("system").find("simulationtime").set("timestep", repr(SERVO_CASES[case]))
    header, data = simulate(tree, cli, library, 3001)
    index = [header.index(COLUMNS[k]) for k in SERVO_COLUMNS]
    out = DATA / f"hopsan_cli_PositionServo_{case.removeprefix('position-servo-')}.csv"
    with out.open("w", newline="") as f:
        f.write(
            f"# source: HopsanCLI (built from Hopsan/hopsan at {COMMIT} without Qt) running"
            " 'Models/Example Models/Position Servo.hmf' unchanged but for its time step,"
            f" {SERVO_CASES[case]:g} s (scripts/hopsan_cases.py {case!r}); node values every 1 ms\n"
        )
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(SERVO_COLUMNS)
        for row in data:
            writer.writerow([f"{float(row[i]):.9g}" for i in index])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source", type=Path, help="Hopsan's 'Position Servo.hmf'")
    parser.add_argument("cli", type=Path, help="the hopsancli binary")
    parser.add_argument("library", type=Path, help="libdefaultcomponentlibrary.so")
    every = sorted([*CASES, *SERVO_CASES, *RECORDS])
    parser.add_argument("--case", action="append", choices=every)
    args = parser.parse_args()
    for case in args.case or every:
        if case in RECORDS:
            print("wrote", run_record(case, args.source, args.cli, args.library))
            continue
        runner = run_servo if case in SERVO_CASES else run
        print("wrote", runner(case, args.source, args.cli, args.library))


if __name__ == "__main__":
    main()
