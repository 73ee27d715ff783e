"""The simulation stack: controller protocol, closed-loop description, integrator parts, backends."""
