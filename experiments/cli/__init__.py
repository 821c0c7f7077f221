"""The lab's subcommands: ``spherelabel bench …``, ``simulate`` and ``ablate``."""
