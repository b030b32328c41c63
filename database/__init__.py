"""Objects, scenes and the exemplar library.

- :mod:`database.shapes`: procedural part-labelled tool meshes (``generate(object_class, seed)``);
- :mod:`database.render`: ray-cast RGB-D scenes of them on a table, with ground truth;
- :mod:`database.exemplars`: the exemplar library (``load_library``, ``get_exemplar``, ``add_exemplar``),
  data in ``database/exemplars/<id>/``;
- :mod:`database.real`: readers for the real evaluation data in ``../shared/data``;
- :mod:`database.scenes`: the bundled demo scenes (``bundled_scene``);
- :mod:`database.weights`: where the transfer network's trained weights are (``trained_weights``,
  ``available_models``), data in ``database/models/``;
- ``database.knowledge`` (the offline reasoner's table) belongs to its service.
"""
