"""What a scene holds, as plain data: the scene specs (``spec``, read from this folder's
``*.yaml``), a scene's layout (room, furniture, objects, camera, lights, target candidates)
and the description of one frame (``frame``). Nothing here renders."""
