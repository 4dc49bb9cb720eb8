"""Run one process of a hosts file: `python -m dsim.run HOSTS.yaml PROCESS` (what `dsim up` starts)."""

from __future__ import annotations

import argparse
import logging
import os
import sys

from . import __version__
from .bus import Bus
from .config import Config, ConfigError, ProcessConf, load
from .rate import realtime
from .runtime import Process


def build(cfg: Config, conf: ProcessConf) -> Process:
    host = cfg.hosts[conf.host]
    params = {**conf.cls.params, **conf.params}
    bus = Bus(cfg.session, conf.name, host=host.name, zenoh_settings=cfg.process_settings(host, conf.name),
              outputs=conf.cls.variables(conf.name, params, conf.driver), inputs=conf.cls.input_patterns(conf.driver),
              period=cfg.sync_period_ms * 1e-3,
              meta={"module": conf.module, "driver": conf.driver, "rate": conf.rate,
                    "parameters": conf.cls.public_params(params),
                    "version": __version__})
    return conf.cls(conf.name, bus, params=params, driver=conf.driver, rate=conf.rate, spin_us=conf.spin_us)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dsim.run", description=__doc__)
    ap.add_argument("hosts")
    ap.add_argument("process")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        cfg = load(args.hosts, only=args.process)  # `dsim up` has checked the whole file
        conf = cfg.process(args.process)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if conf.nice:
        os.nice(conf.nice)  # below the timed loops: a training or a search must not make them miss ticks
    if conf.realtime:  # before any thread starts: zenoh's and the runtime's inherit it
        if not realtime(conf.realtime):
            print(f"warning: {conf.name}: realtime {conf.realtime} (SCHED_FIFO) needs root, CAP_SYS_NICE or an "
                  "rtprio limit (limits.conf); it runs at normal priority", file=sys.stderr)
    return build(cfg, conf).serve()


if __name__ == "__main__":
    sys.exit(main())
