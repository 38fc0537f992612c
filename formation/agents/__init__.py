"""Agents: each robot's law in its own process, over Zenoh (docs/agents.md).

An agent wires one robot's local view (:func:`formation.control.base.local_view`)
to a transport instead of to the in-process simulator; the law functions, the
robot and the imperfections are the in-process ones. Nothing in the core
imports this package.

* :mod:`.wire`: the versioned binary format, the key expressions, the scenario's hash;
* :mod:`.transport`: Zenoh peers on explicit endpoints, TLS with mutual authentication
  off loopback (and ZeroMQ, for the benchmark's comparison);
* :mod:`.inbox`: what an agent has received, and the network rule of the in-process world;
* :mod:`.clock`: lockstep (equal to ``formation-run``) and real time;
* :mod:`.view`: one robot's local view, built once and refilled each sample;
* :mod:`.agent`: one robot's loop, its heartbeat, the fault policy;
* :mod:`.scheduling`: real-time priority (SCHED_FIFO), on request;
* :mod:`.launcher`: the agents started, linked, run, gathered into one output folder;
* :mod:`.records`: the agents' records, the transport's figures;
* :mod:`.certificates`: a test CA for several hosts;
* :mod:`.cli`: ``formation-agents`` and ``formation-agent``.

The modules are imported on use: ``formation-agent`` needs neither the figures nor the viewer.
"""
