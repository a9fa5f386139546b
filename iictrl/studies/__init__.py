"""The paper's numerical studies, built from iictrl blocks."""
