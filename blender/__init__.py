"""The only bpy-side helpers of momo_prt: face objects and attributes, ray casting,
property groups, rendering setup. Operators and the CLI call these; core never does."""
