"""The paper's figures and tables from evaluation records: statistics (:mod:`.stats`), tables
(:mod:`.tables`), figures (:mod:`.figures`), per-experiment artefacts (:mod:`.experiments`) and the
claims-versus-evidence summary (:mod:`.summary`)."""
