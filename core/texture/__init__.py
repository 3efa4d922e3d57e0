"""The fitted face as textures: the UV layout (:mod:`.uv`), the photo and de-lit albedo
textures (:mod:`.photo_texture`) and the textured face as OBJ/MTL and glTF (:mod:`.asset_export`)."""
