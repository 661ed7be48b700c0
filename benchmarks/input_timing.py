"""Closed-loop comparison of ``solver.input_timing``: "advanced" beside "current" on both paper
scenarios, with ON-OFF and with ideal actuators (the table of docs/decisions.md).

Run: ``python benchmarks/input_timing.py`` (about 1 minute once the kernels are cached).
"""

from spacempc import scenario as sc
from spacempc.studies.bench import closed_loop_cost

COLUMNS = ("J_cl", "final_error_m", "settling_time_s", "impulse_Ns", "firings", "clean")


def main() -> None:
    print("| scenario | actuators | input_timing | " + " | ".join(COLUMNS) + " | J_cl vs advanced |")
    print("|---" * (len(COLUMNS) + 4) + "|")
    for name in ("direct", "cooperative"):
        for actuator in ("onoff", "ideal"):
            base = None
            for timing in ("advanced", "current"):
                s = sc.load(name, [f"solver.input_timing={timing}", f"actuator.kind={actuator}"])
                result = sc.build(s).simulate()
                m = dict(result.metrics(sc.build_task(s)))
                m["J_cl"] = closed_loop_cost(result, s)
                base = m["J_cl"] if base is None else base
                cells = [f"{m[k]:.6g}" if isinstance(m[k], float) else str(m[k]) for k in COLUMNS]
                print(f"| {name} | {actuator} | {timing} | " + " | ".join(cells)
                      + f" | {100 * (m['J_cl'] / base - 1):+.2f} % |", flush=True)


if __name__ == "__main__":
    main()
