pub fn load_scene(_p: &std::path::Path) -> crate::error::Result<crate::Scene> { unimplemented!() }
