"""Scene-file objects several test modules share (plain data: each test states what it
checks about them)."""

#: a 40² jade sphere under a directional and an attenuated point light, global ambient 0.2
JADE_TWO_LIGHTS = {
    "image": {"width": 40, "height": 40},
    "camera": {"eye": [0, 0, 3], "fov_y_deg": 45},
    "geometry": {"type": "sphere", "radius": 1},
    "global_ambient": [0.2, 0.2, 0.2],
    "lights": [{"type": "directional", "direction": [-1, -1, -1],
                "diffuse": [0.8, 0.8, 0.8], "specular": [0.8, 0.8, 0.8]},
               {"type": "point", "position": [-2, 1, 2], "attenuation": [1, 0, 0.1]}],
    "material": {"name": "jade"},
}


def one_light_sphere(material: str, size: int) -> dict:
    """A size² unit sphere of a table ``material`` under one directional light (diffuse
    0.8, specular 1) from (-1, -1, -1), global ambient 0.2, camera at (0, 0, 3)."""
    return {
        "image": {"width": int(size), "height": int(size)},
        "camera": {"eye": [0, 0, 3], "fov_y_deg": 45},
        "geometry": {"type": "sphere", "radius": 1},
        "global_ambient": [0.2, 0.2, 0.2],
        "lights": [{"type": "directional", "direction": [-1, -1, -1],
                    "diffuse": [0.8, 0.8, 0.8], "specular": [1, 1, 1]}],
        "material": {"name": material},
    }
