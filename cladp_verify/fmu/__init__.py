"""FMU plants: the plant contract (:mod:`.plant`), facts (:mod:`.info`), compilation of
source FMUs (:mod:`.build`), linearization (:mod:`.linearize`) and the generator of the
shipped source FMUs (:mod:`.source`)."""
