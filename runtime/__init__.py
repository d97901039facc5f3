"""The process runtime every corral node stands on: bus, inbound queue, node, options, metrics, base loop.

Layering: this package imports only :mod:`wire` and :mod:`netem`; :mod:`agent` and
:mod:`world` build their loops on it; the corral application (CLI, launcher,
in-process runner) sits above.

* :mod:`.bus` -- the :class:`~.bus.Bus` interface, :class:`~.bus.ZenohBus` and the Zenoh config;
* :mod:`.memory` -- :class:`~.memory.MemoryHub`, an in-process bus with the same interface (tests);
* :mod:`.inbound` -- a node's subscriptions merged into one queue;
* :mod:`.node` -- :class:`~.node.Node` (publishers, control, report, handshake, liveliness), :class:`~.node.Stop`;
* :mod:`.loop` -- :class:`~.loop.NodeLoop`, the base of every process loop (drain, stop, world gone);
* :mod:`.conf` -- :class:`~.conf.NodeConf`/:class:`~.conf.RunOptions`, node options, scenario loading;
* :mod:`.settings` -- the environment, read in one place;
* :mod:`.metrics` -- the run metrics accumulator.
"""
