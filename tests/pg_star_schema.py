"""The small star schema the PostgreSQL proxy tests join (region ← nation ← cust ← orders), built and analysed.

Both the rewrite tests and the EXPLAIN tests need a four-way join whose forced order PostgreSQL visibly
follows; each adds its own objects after it.
"""

STAR_SCHEMA = """
CREATE TABLE region (r_id int PRIMARY KEY, r_name text NOT NULL);
CREATE TABLE nation (n_id int PRIMARY KEY, n_region int NOT NULL REFERENCES region, n_name text NOT NULL);
CREATE TABLE cust (c_id int PRIMARY KEY, c_nation int NOT NULL REFERENCES nation, c_score int NOT NULL);
CREATE TABLE orders (o_id int PRIMARY KEY, o_cust int NOT NULL REFERENCES cust, o_total numeric(10,2) NOT NULL);
INSERT INTO region SELECT i, 'r' || i FROM generate_series(1, 5) i;
INSERT INTO nation SELECT i, 1 + i % 5, 'n' || i FROM generate_series(1, 25) i;
INSERT INTO cust SELECT i, 1 + i % 25, i % 100 FROM generate_series(1, 2000) i;
INSERT INTO orders SELECT i, 1 + i % 2000, (i % 997) / 10.0 FROM generate_series(1, 20000) i;
ANALYZE;
"""
