"""The subcommands of ``motsfusion-jax``, one module each: ``add_parser(sub)`` registers its options (and
``run``, what the command does: exit status 0, or 2 for bad input), and ``interrupted(args)``, where a module has
one, says what Ctrl-C left."""

#: the subcommands' modules, in the order ``motsfusion-jax --help`` lists them
COMMANDS = ("info", "validate", "synth", "replay", "track", "train_prior", "eval_prior", "export_prior_data", "evaluate", "demo",
            "plot", "config")
