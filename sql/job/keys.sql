-- One primary key per table, on id, as in the JOB schema.

ALTER TABLE aka_name ADD PRIMARY KEY (id);
ALTER TABLE aka_title ADD PRIMARY KEY (id);
ALTER TABLE cast_info ADD PRIMARY KEY (id);
ALTER TABLE char_name ADD PRIMARY KEY (id);
ALTER TABLE comp_cast_type ADD PRIMARY KEY (id);
ALTER TABLE company_name ADD PRIMARY KEY (id);
ALTER TABLE company_type ADD PRIMARY KEY (id);
ALTER TABLE complete_cast ADD PRIMARY KEY (id);
ALTER TABLE info_type ADD PRIMARY KEY (id);
ALTER TABLE keyword ADD PRIMARY KEY (id);
ALTER TABLE kind_type ADD PRIMARY KEY (id);
ALTER TABLE link_type ADD PRIMARY KEY (id);
ALTER TABLE movie_companies ADD PRIMARY KEY (id);
ALTER TABLE movie_info ADD PRIMARY KEY (id);
ALTER TABLE movie_info_idx ADD PRIMARY KEY (id);
ALTER TABLE movie_keyword ADD PRIMARY KEY (id);
ALTER TABLE movie_link ADD PRIMARY KEY (id);
ALTER TABLE name ADD PRIMARY KEY (id);
ALTER TABLE person_info ADD PRIMARY KEY (id);
ALTER TABLE role_type ADD PRIMARY KEY (id);
ALTER TABLE title ADD PRIMARY KEY (id);
