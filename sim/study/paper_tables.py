"""The paper's published figures, for side-by-side comparison (Table 6; "Cube" row label read as
the octahedron's UAV 6, see docs/paper.md)."""

from __future__ import annotations

# mission -> adjacency -> [(positional RMSE m, attitude RMSE rad) per UAV]
TABLE6: dict[str, dict[str, list[tuple[float, float]]]] = {
    "tetrahedron": {
        "constant": [(0.3147, 0.0965), (0.3578, 0.0766), (0.3793, 0.0835), (0.6082, 0.0836)],
        "weighted": [(0.1955, 0.0814), (0.3247, 0.0995), (0.3083, 0.0851), (0.4798, 0.0661)],
    },
    "octahedron": {
        "constant": [
            (0.5228, 0.3404),
            (0.6113, 0.3576),
            (0.3470, 0.1918),
            (0.3400, 0.1482),
            (0.4923, 0.1827),
            (0.3474, 0.1560),
        ],
        "weighted": [
            (0.1298, 0.0892),
            (0.3123, 0.0923),
            (0.3529, 0.1289),
            (0.2440, 0.1006),
            (0.5139, 0.1516),
            (0.2167, 0.0725),
        ],
    },
    "cube": {
        "constant": [
            (0.1523, 0.0798),
            (0.2705, 0.0890),
            (0.3957, 0.1231),
            (0.2099, 0.0947),
            (0.5841, 0.1620),
            (0.5534, 0.1393),
            (0.7108, 0.1231),
            (0.6812, 0.1317),
        ],
        "weighted": [
            (0.1177, 0.0734),
            (0.2440, 0.0862),
            (0.3542, 0.1282),
            (0.0979, 0.0659),
            (0.5152, 0.1327),
            (0.4883, 0.0758),
            (0.6583, 0.1134),
            (0.5844, 0.1344),
        ],
    },
}
