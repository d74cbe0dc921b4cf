"""The physics-simulated cell: a MuJoCo model generated from plain inputs (`world`), and the bridge backend."""
