"""Moving obstacle node: scripted spheres with position, velocity and radius."""
