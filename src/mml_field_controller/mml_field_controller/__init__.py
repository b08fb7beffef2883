"""mml_field_controller: the coil side of the rig (field generator, controller)."""
