"""``python -m formation.agents``: one agent, as ``formation-agent`` (the launcher starts its agents so)."""

import sys

from .cli import agent_main

sys.exit(agent_main())
