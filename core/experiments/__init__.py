"""The tutorial's two experiments: a qualitative real-photo fit and the quantitative
PRT-vs-local study."""
