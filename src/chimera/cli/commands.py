"""Import every command module so that each registers itself on the app."""

from chimera.cli import (  # noqa: F401
    batch_cmd,
    config_cmd,
    demo_cmd,
    eval_cmd,
    info_cmd,
    locate_cmd,
    map_cmd,
    pgo_cmd,
    register_cmd,
    run_cmd,
    synth_cmd,
    vio_cmd,
)
