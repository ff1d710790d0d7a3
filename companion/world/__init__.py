"""companion.world: static threats (:mod:`companion.world.threats`), worlds and scenarios loaded
from ``companion/params/worlds/*.toml`` (:mod:`companion.world.model`, ``load_world``), and the
other environment models (obstacles, link budget). Import the submodules directly."""
