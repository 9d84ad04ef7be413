"""The physical model: the drillstring's sections, its FEM, the modal reduction and the
bit-rock laws with their catalogue of effects."""
