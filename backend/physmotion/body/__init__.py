"""The articulated body: skeleton, rotations, capsules and masses, rigid-body dynamics."""
