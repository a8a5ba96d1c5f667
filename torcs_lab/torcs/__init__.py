"""The simulator bridge: TORCS install discovery, the SCR robot module and client, race
supervision (``race``), ``TorcsEnv`` (``env``)."""
