"""Built-in systems and costs of cacto, registered through the ``cacto`` entry-point group."""
