"""The FreeCAD macro's support code; it runs in FreeCAD's own Python (see ``thicklayer_freecad``)."""
